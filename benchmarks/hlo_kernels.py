#!/usr/bin/env python3
"""Which source lines the kernels of one env step come from, read from an optimised HLO dump.

  python benchmarks/hlo_kernels.py DUMP.hlo.txt[.gz] --steps T [--top 25] [--trip N]

`discount-jax bench --dump-hlo` writes the dumps (raw / env / rollout programs). The outer
`scan` is the `while` whose known trip count is T; every kernel-launching instruction reachable
from its body is counted once per env step and attributed to the `source_file:source_line` of
its JAX name stack (`op_name`, loop and vmap parts dropped). Loops of unknown trip count are counted at `--trip`
iterations (default 1: the solver's minimum), conditionals at their dearest branch (so a reset
that runs on few steps is overstated). On the GPU each such instruction is one kernel launch
(or one library call), which is what a launch-bound step pays for.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import env_latency as el  # noqa: E402 - the HLO parser lives there

_OP_NAME = re.compile(r'op_name="([^"]*)"')
# Name-stack parts that say nothing about where the work comes from.
_NOISE = re.compile(r"^(jit\(.*\)|vmap\(.*\)|while|body|closed_call|eval_jaxpr|cond|branch_\d+_fun|pjit)$")


def _where(op: str, rest: str, depth: int) -> str:
    """The first `depth` informative parts of the instruction's JAX name stack (else its HLO op)."""
    m = _OP_NAME.search(rest)
    if not m:
        return f"(unnamed {op})"
    parts = [p for p in m.group(1).split("/") if not _NOISE.match(p)]
    return "/".join(parts[:depth]) or "(top level)"


def attribute(text: str, steps: int, trip: int = 1, depth: int = 2, by: str = "name") -> tuple[collections.Counter, int]:
    """Kernels per env step by name-stack prefix (`by="name"`) or by loop nest (`by="loop"`), and their total.

    A loop nest reads like `while[5]/while[dyn]/while[50]`: the trip counts of the loops around
    the kernels inside the env step (`dyn`: unknown, counted at `trip`).
    """
    comps, entry = el.parse_hlo(text)
    counts: collections.Counter = collections.Counter()

    def walk(name: str, weight: float, nest: str = "") -> None:
        for op, rest in comps.get(name, []):
            if op in el._NO_KERNEL:
                continue
            if op == "while":
                m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', rest)
                n = int(m.group(1)) if m else trip
                label = f"while[{n if m else 'dyn'}]"
                walk(el._attr(rest, "body"), weight * n, f"{nest}/{label}")
                walk(el._attr(rest, "condition"), weight * (n if m else n + 1), f"{nest}/{label} condition")
                continue
            if op == "conditional":
                if "branch_computations" in rest:
                    names = re.findall(r"%([\w.\-]+)", rest.split("branch_computations=")[-1].split("}")[0])
                else:
                    names = [x for x in (el._attr(rest, "true_computation"), el._attr(rest, "false_computation")) if x]
                sizes = {b: len(comps.get(b, [])) for b in names}
                if sizes:
                    walk(max(sizes, key=sizes.get), weight, f"{nest}/conditional")
                continue
            if op in ("call", "async-start"):
                target = el._attr(rest, "to_apply") or el._attr(rest, "calls")
                if target in comps:
                    walk(target, weight, nest)
                    continue
            key = _where(op, rest, depth) if by == "name" else (nest.lstrip("/") or "(step body)") + f" {op}"
            counts[key] += weight

    outer = el.find_outer_scan(comps, entry, steps)
    if outer is None:
        raise SystemExit(f"no while with known trip count {steps} in the dump")
    body = outer[1]
    walk(body, 1.0)
    return counts, int(sum(counts.values()))


def _read(path: str) -> str:
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        return f.read()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dumps", nargs="+")
    ap.add_argument("--steps", type=int, required=True, help="T: trip count of the outer scan")
    ap.add_argument("--trip", type=int, default=1, help="iterations of loops of unknown trip count")
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--depth", type=int, default=2, help="name-stack parts to group by")
    ap.add_argument("--by", choices=("name", "loop"), default="name", help="group by name stack or loop nest")
    args = ap.parse_args()
    for path in args.dumps:
        counts, total = attribute(_read(path), args.steps, args.trip, args.depth, args.by)
        print(f"\n{os.path.basename(path)}: {total} kernels per env step")
        for where, n in counts.most_common(args.top):
            print(f"  {n:8.0f}  {where}")


if __name__ == "__main__":
    main()
