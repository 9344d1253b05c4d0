#!/usr/bin/env python3
"""Our env step with and without the start pool, one process, one device: a quick A/B.

  python benchmarks/pool_ab.py --task ant --runs 150 --pools 0,8 [--steps 256] [--mjx-impl warp] [--out DIR]

For each pool size P: `make_env(task, start_pool=P)`, R envs from `vmap(reset)` (all at t = 0), a `lax.scan`
of T steps of `vmap(env.step)` with random actions (`bench`'s (a') program), compiled for every P at once
(threads), then timed in turn, twice (A B A B; median of 3 after a warm-up each). Prints each row as it is
measured (a device call that runs out of time still shows the rows it got) and writes DIR/pool_ab.json. At
R >= 150 some episode ends on almost every step for ant, humanoid, hopper and walker2d, and a pool of 8 is
refilled every 110-170 steps (`--count`): the default window of T = 256 steps holds refills, so the pool's row
pays for them as a trainer would (each row gives the count). `--mjx-impl warp` sizes Warp for R worlds.

`--count N` (any device, no timing): how often the reset work runs over N steps of random actions from the
same start, for each P: the steps on which some env's episode ended (each runs a packed round of `masked_reset`
when P = 0) and the steps on which the pools were refilled (P > 0); and how the episodes ended (`count`).
`--warp-option NAME=INT` (repeatable) counts again with one of MuJoCo Warp's model options changed.

`--versus-jax N` (with `--mjx-impl warp`): warp's worlds against JAX's from the same starts over N steps without
resets, world by world (`versus_jax`), before any count; written to DIR/versus_jax.json.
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
import numpy as np
from jax import lax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # bench.py beside this script
import bench  # noqa: E402
from discount_jax import envs, results  # noqa: E402


def program(env: envs.Env, runs: int, steps: int):
    """(lowered env program, its arguments) for R envs of `env` stepping T steps."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), runs))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, runs, env.action_size), minval=-1.0, maxval=1.0)

    def one(state, action):
        nxt = jax.vmap(env.step)(state, action)
        return nxt, _refilled(state, nxt)

    run = jax.jit(lambda s, a: lax.scan(one, s, a))
    return run.lower(states, actions), (states, actions)


def _refilled(state: envs.EnvState, nxt: envs.EnvState) -> jax.Array:
    """Whether this step refilled the pools (False without a pool)."""
    return jnp.bool_(False) if state.pool is None else jnp.any(nxt.pool.first != state.pool.first)


def count(env: envs.Env, runs: int, steps: int, checked: int = 8) -> dict:
    """How often the reset work runs over `steps` steps of random actions, and how the episodes end.

    Steps on which some episode ended (a packed `masked_reset` round without a pool) and on which the pools
    were refilled; episodes ended, the most of them one env ended (and which env; the envs that ended one
    on over half the steps), those that lasted one step, and the transitions whose raw reward or next
    observation was not finite (physics that blew up).  For the env with the most ends: the lengths of its
    first episodes, the first observation entries of the state each of its first `checked` ends came from
    and of the start it took, and `start_error`, the largest difference between a start it took and
    `env.start(key, episode)` computed apart (0 where the reset machinery gives what it promises).
    """
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), runs))

    def one(carry, key):
        state, length = carry
        action = jax.random.uniform(key, (runs, env.action_size), minval=-1.0, maxval=1.0)
        nxt = jax.vmap(env.step)(state, action)
        ended, length = nxt.done > 0.5, length + 1
        ys = (jnp.any(ended), _refilled(state, nxt), ended, jnp.sum(ended & (length == 1)),
              jnp.sum(~jnp.isfinite(nxt.raw_reward)), jnp.sum(~jnp.all(jnp.isfinite(nxt.obs), axis=-1)),
              state.obs[:, :4], nxt.obs, nxt.episode)  # only 4 entries of the state before an end are reported
        return (nxt, jnp.where(ended, 0, length)), ys

    keys = jax.random.split(jax.random.PRNGKey(2), steps)
    start = (states, jnp.zeros(runs, jnp.int32))
    _, ys = jax.jit(lambda c: lax.scan(one, c, keys))(start)
    any_end, refilled, ended, one_step, bad_reward, bad_obs, before, after, episode = ys
    ends = ended.sum(0)
    worst = int(ends.argmax())
    row = {"start_pool": env.start_pool, "steps": steps, "steps_with_an_end": int(any_end.sum()),
           "steps_with_a_refill": int(refilled.sum()), "episodes_ended": int(ended.sum()),
           "most_ends_of_one_env": int(ends.max()), "env_with_most_ends": worst,
           "envs_ending_on_over_half_the_steps": [int(i) for i in jnp.flatnonzero(ends > steps / 2)],
           "one_step_episodes": int(one_step.sum()), "nonfinite_rewards": int(bad_reward.sum()),
           "nonfinite_observations": int(bad_obs.sum())}
    at = [int(i) for i in jnp.flatnonzero(ended[:, worst])]
    row["worst_env_lengths"] = [b - a for a, b in zip([-1] + at, at)][:16]
    if at:
        at = jnp.asarray(at[:checked])
        took, which = after[at, worst], episode[at, worst]
        expected = jax.jit(jax.vmap(lambda e: env.start(states.key[worst], e)[1]))(which)
        row["start_error"] = float(jnp.max(jnp.abs(took - expected)))
        row["worst_env_ends"] = [{"step": int(s), "episode": int(e), "obs_before": [round(float(x), 4) for x in b],
                                  "start_obs": [round(float(x), 4) for x in a[:4]]}
                                 for s, e, b, a in zip(at, which, before[at, worst], took)]
    return row


def versus_jax(task: str, runs: int, steps: int, options: list[tuple[str, int]] = ()) -> dict:
    """Warp against MJX's JAX implementation world by world: R envs from the same starts, `steps` env steps
    of the same random actions without resets (`Env.transition`), the largest |obs difference| of each world.

    Where warp steps every world right the difference grows from float32 rounding (and, at an unconverged
    solver, from the two stopping at different iterates); a world warp steps wrongly stands out from the first
    steps. Gives the worst world's difference per step and the worlds whose difference after one step is over
    100x the median world's. `options`: MuJoCo Warp model options to set first (`with_warp_option`).
    """
    keys = jax.random.split(jax.random.PRNGKey(0), runs)
    obs = {}
    for impl in ("jax", "warp"):
        env = envs.make_env(task, start_pool=0, **(dict(mjx_impl="warp", warp_worlds=runs) if impl == "warp" else {}))
        for option in options if impl == "warp" else ():
            with_warp_option(env, *option)
        acts = jax.random.uniform(jax.random.PRNGKey(1), (steps, runs, env.action_size), minval=-1.0, maxval=1.0)

        def run(k, a, env=env):
            state = jax.vmap(env.reset)(k)
            return lax.scan(lambda s, x: (lambda n: (n, n.obs))(jax.vmap(env.transition)(s, x)), state, a)[1]

        obs[impl] = np.asarray(jax.jit(run)(keys, acts))
    return {"task": task, "runs": runs, "steps": steps, "options": ["=".join(map(str, o)) for o in options],
            **world_report(np.abs(obs["warp"] - obs["jax"]).max(-1))}


def world_report(diff: np.ndarray) -> dict:
    """`versus_jax`'s summary of `diff[step, world]` (a non-finite difference counts as infinite)."""
    diff = np.where(np.isfinite(diff), diff, np.inf)
    first, median = diff[0], float(np.median(diff[0]))
    worst = int(first.argmax())
    return {"median_world_after_1": median, "worst_world_after_1": worst, "worst_after_1": float(first[worst]),
            "worlds_over_100x_median_after_1": [int(i) for i in np.flatnonzero(first > 100 * max(median, 1e-12))],
            "worst_world_per_step": [int(i) for i in diff.argmax(1)],
            "worst_diff_per_step": [float(x) for x in diff.max(1)],
            "median_diff_per_step": [float(x) for x in np.median(diff, 1)]}


def parse_warp_option(text: str) -> tuple[str, int]:
    """`NAME=INT` -> (NAME, INT) for a field of MuJoCo Warp's model options (`OptionWarp`)."""
    from mujoco.mjx.warp import types as warp_types

    name, _, value = text.partition("=")
    allowed = sorted(f.name for f in warp_types.OptionWarp.fields())
    if name not in allowed or not value.lstrip("-").isdigit():
        raise SystemExit(f"--warp-option {text!r}: want NAME=INT with NAME one of {allowed}")
    return name, int(value)


def with_warp_option(env: envs.Env, name: str, value: int) -> None:
    """Sets one of MuJoCo Warp's model options (`sys.opt._impl`) of a warp env in place, before it is traced.

    A diagnostic: e.g. `graph_conditional=0` runs warp's solver as a fixed loop of its iterations instead of a
    CUDA-graph `while` node that stops once every world converged (the same values where it works)."""
    brax_env = env.task.brax_env
    impl = brax_env.sys.opt._impl
    old = getattr(impl, name)
    new = jnp.asarray(value, old.dtype) if isinstance(old, jax.Array) else type(old)(value)  # e.g. ccd_tolerance
    brax_env.sys = brax_env.sys.replace(opt=brax_env.sys.opt.replace(_impl=impl.replace(**{name: new})))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="ant")
    ap.add_argument("--runs", type=int, default=150)
    ap.add_argument("--pools", default="0,8")
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--mjx-impl", default="jax", choices=("jax", "warp"))
    ap.add_argument("--out", default="results/pool_ab")
    ap.add_argument("--count", type=int, default=0, metavar="N", help="count reset rounds over N steps instead")
    ap.add_argument("--versus-jax", type=int, default=0, metavar="N",
                    help="with --mjx-impl warp, first compare warp's worlds with JAX's over N steps (versus_jax)")
    ap.add_argument("--warp-option", action="append", default=[], metavar="NAME=INT",
                    help="with --count or --versus-jax on warp, also run them with this MuJoCo Warp option of the "
                         "model changed (e.g. graph_conditional=0); repeatable, extra rows for each")  # fmt: skip
    args = ap.parse_args()
    pools = [int(p) for p in args.pools.split(",")]
    for p in pools:
        envs.check_start_pool(p)
    if args.runs < 1 or args.steps < 1:
        ap.error(f"--runs {args.runs} and --steps {args.steps} must be >= 1")
    impl = dict(mjx_impl="warp", warp_worlds=args.runs) if args.mjx_impl == "warp" else {}
    options = [parse_warp_option(o) for o in args.warp_option]
    if (options or args.versus_jax) and args.mjx_impl != "warp":
        ap.error("--warp-option and --versus-jax need --mjx-impl warp")
    if options and not (args.count or args.versus_jax):
        ap.error("--warp-option needs --count or --versus-jax")
    dev = jax.devices()[0]
    made_on = {"date": time.strftime("%Y-%m-%d"), "device": f"{dev.device_kind} ({dev.platform})",
               "versions": results.package_versions()}  # fmt: skip
    if args.versus_jax:
        compared = []
        for option in [None, *options]:  # each row printed as it comes: a call cut short still shows it
            compared.append(versus_jax(args.task, args.runs, args.versus_jax, [] if option is None else [option]))
            print(json.dumps(compared[-1]), flush=True)
        os.makedirs(args.out, exist_ok=True)
        results.atomic_write_json(os.path.join(args.out, "versus_jax.json"), {**made_on, "rows": compared})
        if not args.count:
            return
    if args.count:
        rows = []
        for option in [None, *options]:
            for p in pools:
                env = envs.make_env(args.task, start_pool=p, **impl)
                if option is not None:
                    with_warp_option(env, *option)
                rows.append({**count(env, args.runs, args.count), **({"warp_option": "=".join(map(str, option))}
                                                                    if option else {})})  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
        os.makedirs(args.out, exist_ok=True)
        results.atomic_write_json(os.path.join(args.out, "pool_count.json"), {
            "task": args.task, "runs": args.runs, "mjx_impl": args.mjx_impl, **made_on, "rows": rows})
        return
    start = time.perf_counter()
    made = {p: program(envs.make_env(args.task, start_pool=p, **impl), args.runs, args.steps) for p in pools}
    print(f"traced {len(made)} programs ({time.perf_counter() - start:.0f} s)", flush=True)
    with futures.ThreadPoolExecutor(len(made)) as pool:
        compiled = dict(zip(made, pool.map(lambda p: made[p][0].compile(), made)))
    print(f"compiled ({time.perf_counter() - start:.0f} s)", flush=True)
    report = {"task": args.task, "runs": args.runs, "steps": args.steps, "mjx_impl": args.mjx_impl, **made_on,
              "rows": []}
    for round_ in range(2):  # A B A B: a drift of the machine shows as a difference between the rounds
        for p, fn in compiled.items():
            call_args = made[p][1]
            seconds = bench._timed(fn, call_args, 3)
            _, refilled = fn(*call_args)
            row = {"round": round_, "start_pool": p, "env_ms_per_step": 1e3 * seconds / args.steps,
                   "refills": int(refilled.sum())}
            report["rows"].append(row)
            print(json.dumps(row), flush=True)
    os.makedirs(args.out, exist_ok=True)
    results.atomic_write_json(os.path.join(args.out, "pool_ab.json"), report)
    print(f"{report['device']}, {report['date']}: {args.task} ({args.mjx_impl}) R = {args.runs}: " + "; ".join(
        f"pool {r['start_pool']} ({r['refills']} refills): {r['env_ms_per_step']:.3f} ms/step"
        for r in report["rows"]), flush=True)


if __name__ == "__main__":
    main()
