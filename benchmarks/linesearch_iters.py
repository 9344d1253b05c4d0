#!/usr/bin/env python3
"""How many iterations MJX's line search really needs, per env and over a batch (issue 7).

  python benchmarks/linesearch_iters.py --task halfcheetah [--envs 64] [--steps 100] [--out DIR]

MJX (mujoco-mjx 3.17) runs its line search as `_while_loop_scan`: a `scan` of `ls_iterations`
steps whose body is `cond(not done, iterate, no-op)`. Under `vmap` that `cond` becomes a
`select`, so a batched step always pays for all `ls_iterations` iterations (50 for
halfcheetah, walker2d, hopper). This script swaps in a `while_loop` with the same result (body
while not done, at most `ls_iterations` times; checked bit for bit against the scan here) and
records the trip count of every line search of every env, random actions from Brax's reset
states. A batched early-exit loop would run the maximum over the batch, which the script
estimates by resampling for several batch sizes. With `--chunk K1,K2` it also times MJX's loop against
`discount_jax.linesearch`'s chunked ones (same process, alternating calls, median of 5; `--single-chunk-while`
adds, for a chunk that holds the whole cap, the `while` the library leaves out there); `--newton-unroll`
adds the default line search with MJX's Newton loop (`solve`'s `while_loop`, at most `opt.iterations` trips)
run as one unrolled chunk too, and as a rolled `scan` with no `while` — experiments, not library options.
Runs on any device; prints and writes JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax


def early_exit(record: list):
    """`_while_loop_scan(cond, body, init, max_iter)` as a `while_loop`, recording its trip count."""

    def loop(cond_fun, body_fun, init_val, max_iter):
        def cond(carry):
            val, i = carry
            return (i < max_iter) & cond_fun(val)

        def body(carry):
            val, i = carry
            return body_fun(val), i + 1

        val, trips = lax.while_loop(cond, body, (init_val, jnp.zeros((), jnp.int32)))
        if record is not None:
            jax.debug.callback(lambda x: record.append(np.asarray(x).reshape(-1)), trips)
        return val

    return loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="halfcheetah")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100, help="env steps (each n_frames physics steps)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--chunk", default="", help="also time MJX's loop against chunks of these sizes (e.g. 4,8,16)")
    ap.add_argument("--unroll", action="store_true", help="with --chunk: also each chunk size with its scan unrolled")
    ap.add_argument("--newton-unroll", action="store_true",
                    help="with --chunk: also the default line search with MJX's Newton loop unrolled")
    ap.add_argument("--single-chunk-while", action="store_true",
                    help="with --chunk: also each chunk size that holds the whole cap with its `while` kept")
    ap.add_argument("--no-count", action="store_true", help="only the timing: skip recording trip counts")
    args = ap.parse_args()
    path = os.path.join(args.out, f"linesearch_{args.task}_{args.envs}envs.json") if args.out else None
    if path and os.path.exists(path):
        raise SystemExit(f"{path} exists; not writing over it (choose another --out)")

    from brax import envs as brax_envs
    from mujoco.mjx._src import solver

    env = brax_envs.get_environment(args.task, backend="mjx")
    keys = jax.random.split(jax.random.PRNGKey(0), args.envs)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (args.steps, args.envs, env.action_size), minval=-1.0,
                                 maxval=1.0)  # fmt: skip

    def program():
        # A new function each time: jit's trace cache would otherwise reuse the first trace.
        def run(state, acts):
            return lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), s.pipeline_state.q), state, acts)[1]

        return jax.jit(run)

    record: list = []
    original = solver._while_loop_scan
    with jax.numpy_rank_promotion("allow"):
        start = jax.jit(jax.vmap(env.reset))(keys)
        q_scan = program()(start, actions)
        solver._while_loop_scan = early_exit(None)
        try:
            q_early = program()(start, actions)
            if not args.no_count:
                solver._while_loop_scan = early_exit(record)
                jax.block_until_ready(program()(start, actions))
        finally:
            solver._while_loop_scan = original
    iterations = int(env.sys.opt.iterations)
    cap = int(env.sys.opt.ls_iterations)
    timing = time_chunked(args, program, start, actions, iterations, cap) if args.chunk else {}
    result = {
        "task": args.task, "envs": args.envs, "steps": args.steps, "device": jax.devices()[0].device_kind,
        "date": datetime.date.today().isoformat(), "jax": jax.__version__,
        "ls_iterations_cap": int(env.sys.opt.ls_iterations), "solver_iterations_cap": int(env.sys.opt.iterations),
        "identical_to_scan": bool(jnp.all(q_scan == q_early)), **timing,
    }  # fmt: skip
    if record:
        result.update(trip_counts(np.concatenate(record)))
    print(json.dumps(result, indent=1))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(path, "w") as f:
            json.dump(result, f, indent=1)


class _Proxy:
    """`target`'s attributes, but for those in `override`."""

    def __init__(self, target, **override):
        self._target, self._override = target, override

    def __getattr__(self, name):
        return self._override[name] if name in self._override else getattr(self._target, name)


@contextlib.contextmanager
def newton_unrolled(iterations: int, keep_while: bool = True):
    """While tracing inside it, MJX's `solve` runs its Newton `while_loop` as one chunk of `iterations`.

    `keep_while`: one unrolled chunk inside a `while` (skipped where every env has converged); otherwise
    a rolled `scan` of `iterations` `cond`s with no `while` (no read-back of the loop condition).
    `solve`'s loop condition already stops at `opt.iterations` trips, so a chunked loop capped there runs
    the same `body` calls on every env (same values). `solve` reaches `while_loop` through its module's
    `jax`, which is swapped for a proxy; nothing else in the solver module calls `jax.lax.while_loop`.
    """
    from mujoco.mjx._src import solver

    from discount_jax.linesearch import chunked_while_loop_scan

    if keep_while:
        loop = lambda c, b, v: chunked_while_loop_scan(c, b, v, iterations, iterations)  # noqa: E731
    else:  # the line search's loop as this context finds it: MJX's, or the library's (MJX's for a cap <= chunk)
        scan = solver._while_loop_scan
        loop = lambda c, b, v: scan(c, b, v, iterations)  # noqa: E731
    original = solver.jax
    solver.jax = _Proxy(jax, lax=_Proxy(jax.lax, while_loop=loop))
    try:
        yield
    finally:
        solver.jax = original


def time_chunked(args, program, start, actions, iterations: int, cap: int) -> dict:
    """Same process, alternating calls, median of 5: MJX's loop against each chunked one (checked identical)."""
    from discount_jax.linesearch import DEFAULT_CHUNK, chunked_linesearch, runs_in_chunks

    variants = [(int(k), False, False) for k in args.chunk.split(",")]
    variants += [(k, True, False) for k, _, _ in variants] if args.unroll else []
    variants += [(k, u, True) for k, u, _ in variants if not runs_in_chunks(cap, k)] if args.single_chunk_while else []
    with jax.numpy_rank_promotion("allow"):
        programs, compile_s = {"mjx_loop": program().lower(start, actions).compile()}, {}
        for k, unroll, keep_while in variants:
            name = f"chunked_{k}" + ("_unrolled" if unroll else "") + ("_while" if keep_while else "")
            t0 = time.perf_counter()
            with chunked_linesearch(k, unroll, keep_while):
                programs[name] = program().lower(start, actions).compile()
            compile_s[name] = time.perf_counter() - t0
        if args.newton_unroll and iterations > 1:  # with one iteration MJX's solve has no loop
            t0 = time.perf_counter()
            with chunked_linesearch(DEFAULT_CHUNK), newton_unrolled(iterations):
                programs["default_newton_unrolled"] = program().lower(start, actions).compile()
            compile_s["default_newton_unrolled"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            with chunked_linesearch(DEFAULT_CHUNK), newton_unrolled(iterations, keep_while=False):
                programs["default_newton_scan"] = program().lower(start, actions).compile()
            compile_s["default_newton_scan"] = time.perf_counter() - t0
        # On a GPU MJX itself is not bitwise deterministic from call to call (mjx_loop against itself is the
        # baseline), so the difference is reported rather than asserted; the CPU test asserts equality.
        reference = programs["mjx_loop"](start, actions)
        max_diff = {name: float(jnp.max(jnp.abs(fn(start, actions) - reference))) for name, fn in programs.items()}
        times = {name: [] for name in programs}
        for _ in range(5):
            for name, fn in programs.items():
                jax.block_until_ready(fn(start, actions))
                t0 = time.perf_counter()
                jax.block_until_ready(fn(start, actions))
                times[name].append((time.perf_counter() - t0) / args.steps * 1e3)
    return {"ms_per_env_step_median": {name: float(np.median(v)) for name, v in times.items()},
            "trace_and_compile_s": compile_s, "max_abs_q_diff_to_mjx_loop": max_diff}  # fmt: skip


def trip_counts(trips: np.ndarray) -> dict:
    """Distribution of the line searches' trip counts, and the expected maximum over a batch (resampled)."""
    rng = np.random.default_rng(0)
    batch_max = {n: float(np.mean([trips[rng.integers(0, trips.size, n)].max() for _ in range(2000)]))
                 for n in (1, 16, 150, 1050)}  # fmt: skip
    return {
        "line_searches": int(trips.size), "mean": float(trips.mean()), "median": float(np.median(trips)),
        "p90": float(np.percentile(trips, 90)), "p99": float(np.percentile(trips, 99)), "max": int(trips.max()),
        "survival": {k: float((trips > k).mean()) for k in (1, 2, 4, 8, 16, 25, 40)},
        "expected_batch_max": batch_max,
    }  # fmt: skip


if __name__ == "__main__":
    main()
