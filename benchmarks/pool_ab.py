#!/usr/bin/env python3
"""Our env step with and without the opt-in start pool, one process, one device: a quick A/B.

  python benchmarks/pool_ab.py --task ant --runs 150 --pools 0,8 [--steps 32] [--out DIR]

For each pool size P: `make_env(task, start_pool=P)`, R envs from `vmap(reset)` (all at t = 0), a `lax.scan`
of T steps of `vmap(env.step)` with random actions (`bench`'s (a') program), compiled for every P at once
(threads), then timed in turn (median of 3 after a warm-up). Prints each row as it is measured (a device call
that runs out of time still shows the rows it got) and writes DIR/pool_ab.json. Episodes start in step, so at
R >= 150 most of them end inside T = 32 steps for ant, humanoid, hopper and walker2d; a pool of P >= 2 is not
refilled inside the window (the row says), so the refill's own cost is `bench --start-pool`'s `refill` row.

`--count N` (any device, no timing): how often the reset work runs over N steps of random actions from the
same start, for each P: the steps on which some env's episode ended (each runs a packed round of `masked_reset`
when P = 0) and the steps on which the pools were refilled (P > 0).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
from jax import lax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from discount_jax import bench, envs, results  # noqa: E402


def program(env: envs.Env, runs: int, steps: int):
    """(lowered env program, its arguments) for R envs of `env` stepping T steps."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), runs))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, runs, env.action_size), minval=-1.0, maxval=1.0)
    run = jax.jit(lambda s, a: lax.scan(lambda c, x: (jax.vmap(env.step)(c, x), None), s, a)[0])
    return run.lower(states, actions), (states, actions)


def count(env: envs.Env, runs: int, steps: int) -> dict:
    """Steps (of `steps`) on which some episode ended, and on which the pools were refilled."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), runs))

    def one(state, key):
        action = jax.random.uniform(key, (runs, env.action_size), minval=-1.0, maxval=1.0)
        nxt = jax.vmap(env.step)(state, action)
        refilled = jnp.any(nxt.pool_first != state.pool_first) if env.start_pool else jnp.bool_(False)
        return nxt, (jnp.any(nxt.done > 0.5), refilled, jnp.sum(nxt.done > 0.5))

    keys = jax.random.split(jax.random.PRNGKey(2), steps)
    _, (ended, refilled, episodes) = jax.jit(lambda s: lax.scan(one, s, keys))(states)
    return {"start_pool": env.start_pool, "steps": steps, "steps_with_an_end": int(ended.sum()),
            "steps_with_a_refill": int(refilled.sum()), "episodes_ended": int(episodes.sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="ant")
    ap.add_argument("--runs", type=int, default=150)
    ap.add_argument("--pools", default="0,8")
    ap.add_argument("--steps", type=int, default=32)
    ap.add_argument("--out", default="results/pool_ab")
    ap.add_argument("--count", type=int, default=0, metavar="N", help="count reset rounds over N steps instead")
    args = ap.parse_args()
    pools = [int(p) for p in args.pools.split(",")]
    for p in pools:
        envs.check_start_pool(p)
    if args.count:
        rows = [count(envs.make_env(args.task, start_pool=p), args.runs, args.count) for p in pools]
        for row in rows:
            print(json.dumps(row), flush=True)
        os.makedirs(args.out, exist_ok=True)
        results.atomic_write_json(os.path.join(args.out, "pool_count.json"), {
            "task": args.task, "runs": args.runs, "date": time.strftime("%Y-%m-%d"), "rows": rows})
        return
    start = time.perf_counter()
    made = {p: program(envs.make_env(args.task, start_pool=p), args.runs, args.steps) for p in pools}
    print(f"traced {len(made)} programs ({time.perf_counter() - start:.0f} s)", flush=True)
    with futures.ThreadPoolExecutor(len(made)) as pool:
        compiled = dict(zip(made, pool.map(lambda p: made[p][0].compile(), made)))
    print(f"compiled ({time.perf_counter() - start:.0f} s)", flush=True)
    dev = jax.devices()[0]
    report = {"task": args.task, "runs": args.runs, "steps": args.steps, "date": time.strftime("%Y-%m-%d"),
              "device": f"{dev.device_kind} ({dev.platform})", "versions": results.package_versions(), "rows": []}
    for p, fn in compiled.items():
        call_args = made[p][1]
        seconds = bench._timed(fn, call_args, 3)
        out = fn(*call_args)
        row = {"start_pool": p, "env_ms_per_step": 1e3 * seconds / args.steps,
               "episodes_ended": int(jnp.sum(out.t != args.steps)),
               "refilled": None if out.pool_first is None else bool(jnp.any(out.pool_first != call_args[0].pool_first))}
        report["rows"].append(row)
        print(json.dumps(row), flush=True)
    os.makedirs(args.out, exist_ok=True)
    results.atomic_write_json(os.path.join(args.out, "pool_ab.json"), report)
    print(f"{report['device']}, {report['date']}: {args.task} R = {args.runs}: " + "; ".join(
        f"pool {r['start_pool']}: {r['env_ms_per_step']:.3f} ms/step" for r in report["rows"]), flush=True)


if __name__ == "__main__":
    main()
