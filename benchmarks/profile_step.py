#!/usr/bin/env python3
"""Where the time of one env step goes on the device: the JAX profiler's kernel timeline, per program.

  python benchmarks/profile_step.py --task ant --runs 150 [--steps 32] [--programs raw,transition,env,rollout]
                                    [--out DIR] [--top 20]

Builds `discount-jax bench`'s stepping programs (`bench.TaskPrograms`: (a) raw MJX step, (a'') our step
without the auto-reset, (a') our step, (c) the rollout), compiles them all, then times each (median of 3,
as `bench` does) and runs it 3 times more under `jax.profiler.trace`, and reads the trace back
(`jax.profiler.ProfileData`). Per program and env step:

- ms unprofiled / profiled: wall time / T, without and with the profiler. The profiler slows the host's
  launches (about 2x on the GPU machine), not the kernels, so only the unprofiled time compares with `bench`;
- kernels and busy ms: the device's kernel events of that program (on the CPU: XLA's thunks) and the sum
  of their durations. Idle = unprofiled - busy: the time the device waits on the host (launches,
  read-backs); near 0 means the step is bound by its kernels' own run time;
- device-to-host copies: what a `while`'s or `conditional`'s predicate costs (one read-back each);
- the ops with the most device time, named by their JAX source (the HLO's `op_name`).

Writes DIR/profile.json and DIR/profile.md; the raw traces (large) go to --trace-dir or a temporary folder.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import shutil
import sys
import tempfile
import time
from typing import Any

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from discount_jax import bench, results  # noqa: E402

CALLS = 3
_OP_NAME = re.compile(r'^\s*%?([\w.\-]+) = .*?op_name="([^"]*)"', re.M)
_OPCODE = re.compile(r'^\s*%?([\w.\-]+) = .*?[\]})] ([a-z][a-z0-9\-]*)\((?:%|\))', re.M)
# Thunks that contain other thunks (on the CPU their events nest): counted through their contents.
_CONTAINERS = {"while", "conditional", "call", "async-start", "async-done"}
# Name-stack parts that say nothing about where the work comes from.
_NOISE = re.compile(r"^(jit\(.*\)|vmap\(.*\)|while|body|closed_call|eval_jaxpr|cond|branch_\d+_fun|pjit|checkpoint)$")
_D2H = re.compile(r"memcpy.*d(evice)?to?h|dtoh|d2h", re.I)
_H2D = re.compile(r"memcpy.*h(ost)?to?d|htod|h2d", re.I)


def containers(hlo_text: str) -> set[str]:
    """Names of the HLO instructions whose thunk runs other thunks (loops, branches, calls)."""
    return {name for name, op in _OPCODE.findall(hlo_text) if op in _CONTAINERS}


def op_sources(hlo_text: str, depth: int = 3) -> dict[str, str]:
    """HLO instruction name -> the first `depth` informative parts of its JAX name stack."""
    out = dict(_OPCODE.findall(hlo_text))  # unnamed instructions by their opcode
    for name, stack in _OP_NAME.findall(hlo_text):
        parts = [p for p in stack.split("/") if not _NOISE.match(p)]
        out[name] = "/".join(parts[:depth]) or "(top level)"
    return out


def _stats(event) -> dict[str, Any]:
    try:
        return dict(event.stats)
    except Exception:  # noqa: BLE001 - a stat the reader cannot decode
        return {}


def read_trace(trace_dir: str) -> list[dict[str, Any]]:
    """Every event of the newest trace under `trace_dir`: plane, line, name, start/duration (ns), stats."""
    paths = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True), key=os.path.getmtime)
    if not paths:
        raise SystemExit(f"no .xplane.pb under {trace_dir}")
    data = jax.profiler.ProfileData.from_file(paths[-1])
    events = []
    for plane in data.planes:
        for line in plane.lines:
            for e in line.events:
                events.append(dict(plane=plane.name, line=line.name, name=e.name, start=e.start_ns,
                                   dur=e.duration_ns, stats=_stats(e)))  # fmt: skip
    return events


def summarise(events: list[dict[str, Any]], module: str, wall_s: float, steps: int, sources: dict[str, str],
              top: int, skip: set[str] = frozenset()) -> dict[str, Any]:  # fmt: skip
    """Per env step: kernels, busy time, device-to-host copies and the dearest ops of HLO module `module`."""
    device_planes = {e["plane"] for e in events if e["plane"].startswith("/device:")}
    on_device = bool(device_planes)
    mine = [e for e in events if e["stats"].get("hlo_module") == module and (e["plane"] in device_planes or not on_device)
            and not e["name"].startswith("end: ") and str(e["stats"].get("hlo_op")) not in skip]  # fmt: skip
    kernels = [e for e in mine if not _D2H.search(e["name"]) and not _H2D.search(e["name"])]
    copies_d2h = [e for e in events if e["plane"] in device_planes and _D2H.search(e["name"])]
    per_step = 1.0 / (CALLS * steps)
    host_names: collections.Counter = collections.Counter()
    host_ns: collections.Counter = collections.Counter()
    for e in events:
        if not e["plane"].startswith("/device:") and e["plane"] != "/host:metadata":
            name = re.sub(r"[._]\d+\b", "", e["name"])  # one row per kind, not per instruction
            host_names[name] += 1
            host_ns[name] += e["dur"]
    by_op: collections.Counter = collections.Counter()
    count_op: collections.Counter = collections.Counter()
    for e in kernels:
        op = str(e["stats"].get("hlo_op", e["name"]))
        where = sources.get(op, op)
        by_op[where] += e["dur"]
        count_op[where] += 1
    busy_ns = sum(e["dur"] for e in kernels)
    span = (max(e["start"] + e["dur"] for e in kernels) - min(e["start"] for e in kernels)) if kernels else 0
    return {
        "wall_ms_per_step": 1e3 * wall_s / steps,
        "kernels_per_step": len(kernels) * per_step,
        "busy_ms_per_step": 1e-6 * busy_ns * per_step,
        "device_span_ms_per_step": 1e-6 * span * per_step,
        "d2h_copies_per_step": len(copies_d2h) * per_step,
        "device": on_device,
        # The host's side of a step (CUDA API calls, XLA's thunks): what it launches and waits on.
        "host_events": [{"name": n, "per_step": c * per_step, "ms_per_step": 1e-6 * host_ns[n] * per_step}
                        for n, c in host_names.most_common(top)],  # fmt: skip
        "top": [{"where": w, "ms_per_step": 1e-6 * ns * per_step, "kernels_per_step": count_op[w] * per_step}
                for w, ns in by_op.most_common(top)],  # fmt: skip
    }


def render(report: dict[str, Any]) -> str:
    lines = [f"# Profile: {report['task']} R = {report['runs']}, T = {report['steps']} steps",
             "", f"{report['device']}, {report['date']}; {report['versions']}; {CALLS} calls per program under "
             "`jax.profiler`, per env step.", "",
             "| program | ms unprofiled | ms profiled | kernels | busy ms | idle ms (unprofiled - busy) "
             "| device-to-host copies |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, p in report["programs"].items():
        unprofiled = p.get("unprofiled_ms_per_step")
        u, idle = ("—", "—") if unprofiled is None else (f"{unprofiled:.3f}", f"{p['idle_ms_per_step']:.3f}")
        lines.append(f"| {name} | {u} | {p['wall_ms_per_step']:.3f} | {p['kernels_per_step']:.0f} "
                     f"| {p['busy_ms_per_step']:.3f} | {idle} | {p['d2h_copies_per_step']:.1f} |")  # fmt: skip
    for name, p in report["programs"].items():
        lines += ["", f"## {name}: the ops with the most device time", "",
                  "| where (JAX name stack) | ms per step | kernels per step |", "|---|---|---|"]  # fmt: skip
        lines += [f"| `{t['where']}` | {t['ms_per_step']:.4f} | {t['kernels_per_step']:.1f} |" for t in p["top"]]
        lines += ["", f"{name}: the host's most frequent events (CUDA API calls, thunks)", "",
                  "| host event | per step | ms per step |", "|---|---|---|"]
        lines += [f"| `{h['name'][:80]}` | {h['per_step']:.1f} | {h['ms_per_step']:.4f} |" for h in p["host_events"]]
    return "\n".join(lines) + "\n"


PROGRAMS = ("raw", "transition", "env", "rollout", "mjx_loop")


def check_programs(programs: list[str]) -> None:
    bad = [p for p in programs if p not in PROGRAMS]
    if bad or not programs:
        raise ValueError(f"programs {programs!r}: each must be one of {', '.join(PROGRAMS)}")


def profile(task: str, runs: int, steps: int, programs: list[str], top: int = 20, depth: int = 3,
            trace_root: str | None = None, log=print, on_program=None) -> dict[str, Any]:  # fmt: skip
    """The report of `main` for `programs` of `task` at R = `runs`; `on_program(report)` after each one."""
    check_programs(programs)
    start = time.perf_counter()
    tp = bench.TaskPrograms(task, "mjx", steps, (2048, 32, 10), runs)
    made = tp.programs(runs, full=False, transition="transition" in programs)
    log(f"traced {task} R={runs} ({time.perf_counter() - start:.0f} s)")
    compiled = {}
    for name in programs:
        if name not in made:
            log(f"{name}: not a program of this task, skipped")
            continue
        lowered, call_args = made[name]
        compiled[name] = (lowered.compile(), call_args)
        log(f"compiled {name} ({time.perf_counter() - start:.0f} s)")
    trace_root = trace_root or tempfile.mkdtemp(prefix="profile_step-")
    dev = jax.devices()[0]
    versions = ", ".join(f"{k} {v}" for k, v in results.package_versions().items())
    report = {"task": task, "runs": runs, "steps": steps, "device": f"{dev.device_kind} ({dev.platform})",
              "date": time.strftime("%Y-%m-%d"), "versions": versions, "programs": {}}  # fmt: skip
    for name, (program, call_args) in compiled.items():
        # Unprofiled first (the profiler slows the host's launches, not the kernels): wall - busy is the idle.
        unprofiled = bench._timed(program, call_args, CALLS)
        trace_dir = os.path.join(trace_root, name)
        shutil.rmtree(trace_dir, ignore_errors=True)
        with jax.profiler.trace(trace_dir):
            t0 = time.perf_counter()
            for _ in range(CALLS):
                jax.block_until_ready(program(*call_args))
            wall = (time.perf_counter() - t0) / CALLS
        hlo = program.as_text()
        module = re.search(r"^HloModule ([\w.\-]+)", hlo, re.M).group(1)
        p = summarise(read_trace(trace_dir), module, wall, steps, op_sources(hlo, depth), top, containers(hlo))
        p["unprofiled_ms_per_step"] = 1e3 * unprofiled / steps
        p["idle_ms_per_step"] = p["unprofiled_ms_per_step"] - p["busy_ms_per_step"]
        report["programs"][name] = p
        log(f"{name}: {p['unprofiled_ms_per_step']:.3f} ms/step unprofiled ({p['wall_ms_per_step']:.3f} profiled), "
            f"{p['kernels_per_step']:.0f} kernels, busy {p['busy_ms_per_step']:.3f} ms, "
            f"d2h {p['d2h_copies_per_step']:.1f}/step")  # fmt: skip
        if on_program:
            on_program(report)
    return report


def _write(path: str, text: str) -> None:
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="ant")
    ap.add_argument("--runs", type=int, default=150)
    ap.add_argument("--steps", type=int, default=32)
    ap.add_argument("--programs", default="raw,transition,env,rollout")
    ap.add_argument("--out", default="results/profile")
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--trace-dir", default=None, help="where the raw traces go (default: a temporary folder)")
    ap.add_argument("--depth", type=int, default=3, help="name-stack parts that name an op")
    args = ap.parse_args()
    programs = args.programs.split(",")
    try:
        check_programs(programs)
    except ValueError as e:
        raise SystemExit(f"--programs: {e}") from None
    os.makedirs(args.out, exist_ok=True)

    def save(report: dict[str, Any]) -> None:
        _write(os.path.join(args.out, "profile.json"), json.dumps(report, indent=1))
        _write(os.path.join(args.out, "profile.md"), render(report))

    report = profile(args.task, args.runs, args.steps, programs, args.top, args.depth, args.trace_dir,
                     log=lambda m: print(m, flush=True), on_program=save)  # fmt: skip
    print(render(report))


if __name__ == "__main__":
    main()
