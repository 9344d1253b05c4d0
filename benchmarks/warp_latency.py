#!/usr/bin/env python3
"""MuJoCo Warp against MJX's JAX implementation: the raw env step of Brax's tasks, side by side (issue 7).

  python benchmarks/warp_latency.py --tasks halfcheetah,humanoid --batches 1,1050 --out DIR

Needs `warp-lang` (mujoco-mjx 3.17 pins 1.18.0; its wheel is 149 MB, more than one device call carries:
`benchmarks/warp_wheel.sh` packs it into two pieces that two calls bring to a warm machine). Without warp
only the JAX rows are timed and every warp row says why it is missing.

Per task, the model is Brax's own (`brax.envs.get_environment(task, backend="mjx")`): its XML with the solver
options Brax sets for MJX (ant and humanoid: Newton, 1 iteration, 4 line-search steps) copied into the
`MjModel` that both implementations are built from, and Brax's `n_frames` physics steps per env step.
Warp's buffers get the JAX implementation's sizes: `njmax` its constraint rows per world and `naconmax` its
contact slots times the batch, so no contact is dropped.

Timed (`impl` = jax, warp): `jit(scan over T env steps of vmap(n_frames x mjx.step))` from qpos0 + U(-0.1, 0.1)
noise and uniform random controls in the actuators' range; compiled ahead, one warm-up call, median of 3,
per env step for the whole batch. Fidelity (warp is the same MuJoCo physics in another float32
implementation, so its trajectories differ as rounding differs): the same T-step program called until
1000 env steps, same start and controls, for `--fidelity-batch` envs; the mean root x displacement
(qpos[0], what the forward reward integrates) of warp against jax, beside the chaos baseline — jax against
jax from a start perturbed by 1e-6.

Writes DIR/warp_latency.json after every row and DIR/warp_latency.md at the end.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import traceback
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from discount_jax import mjx_warp, results  # noqa: E402

FIDELITY_STEPS = 1000


def brax_env(task: str, solver: tuple[int, int] | None = None) -> Any:
    """Brax's MJX env of `task`, with `solver` = (iterations, ls_iterations) in place of its own if given."""
    import brax.envs

    env = brax.envs.get_environment(task, backend="mjx")
    if solver is not None:
        env.sys = env.sys.tree_replace({"opt.iterations": solver[0], "opt.ls_iterations": solver[1]})
    return env


def brax_model(task: str, solver: tuple[int, int] | None = None) -> tuple[Any, int]:
    """Brax's MuJoCo model of `task` with the solver options Brax sets for MJX (or `solver`), and its n_frames."""
    env = brax_env(task, solver)
    return mjx_warp.mj_model(env.sys), int(env._n_frames)


def warp_available() -> str | None:
    """None if MJX can run its warp implementation here, else why not."""
    return mjx_warp.unavailable()




def stepper(model: Any, impl: str, batch: int, n_frames: int, steps: int) -> tuple[Callable, Callable]:
    """(init(key, perturb) -> batched data, run(data, controls) -> data after `steps` env steps), jitted."""
    from mujoco import mjx

    njmax, ncon = mjx_warp.sizes(model)
    kwargs = {} if impl == "jax" else dict(njmax=njmax, naconmax=ncon * batch)
    mx = mjx.put_model(model, impl=impl)

    @jax.jit
    def init(key: jax.Array, perturb: jax.Array) -> Any:
        def one(k):
            data = mjx.make_data(model, impl=impl, **kwargs)
            noise = jax.random.uniform(k, (model.nq,), minval=-0.1, maxval=0.1)
            return data.replace(qpos=jnp.asarray(model.qpos0, jnp.float32) + noise + perturb)

        return jax.vmap(one)(jax.random.split(key, batch))

    @jax.jit
    def run(data: Any, controls: jax.Array) -> Any:
        def env_step(d, ctrl):
            d = d.replace(ctrl=ctrl)
            for _ in range(n_frames):
                d = jax.vmap(mjx.step, in_axes=(None, 0))(mx, d)
            return d, None

        return jax.lax.scan(env_step, data, controls)[0]

    return init, run


def controls(model: Any, key: jax.Array, steps: int, batch: int) -> jax.Array:
    low, high = (jnp.asarray(model.actuator_ctrlrange[:, i], jnp.float32) for i in (0, 1))
    return jax.random.uniform(key, (steps, batch, model.nu), minval=low, maxval=high)


def time_impl(model, impl, batch, n_frames, steps, fidelity_batch) -> dict[str, Any]:
    """Compile, time and (at the fidelity batch) run 1000 env steps of one implementation."""
    init, run = stepper(model, impl, batch, n_frames, steps)
    key = jax.random.PRNGKey(0)
    data = jax.block_until_ready(init(key, jnp.float32(0.0)))
    acts = controls(model, jax.random.PRNGKey(1), steps, batch)
    start = time.perf_counter()
    compiled = run.lower(data, acts).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(data, acts))  # warm-up
    walls = []
    for _ in range(3):
        start = time.perf_counter()
        jax.block_until_ready(compiled(data, acts))
        walls.append(time.perf_counter() - start)
    ms = 1e3 * statistics.median(walls) / steps
    row = dict(impl=impl, batch=batch, ms_per_env_step=ms, env_steps_per_s=batch * 1e3 / ms, compile_s=compile_s)
    if batch == fidelity_batch:
        row["x_after_1000"] = {}
        for name, perturb in (("start", 0.0), ("perturbed", 1e-6)):
            if impl != "jax" and name == "perturbed":
                continue
            d = first = init(key, jnp.float32(perturb))
            for i in range(FIDELITY_STEPS // steps):
                d = compiled(d, controls(model, jax.random.PRNGKey(100 + i), steps, batch))
            row["x_after_1000"][name] = np.asarray(d.qpos[:, 0] - first.qpos[:, 0]).tolist()
    return row


def brax_returns(task: str, batch: int, steps: int, solver: tuple[int, int] | None = None) -> dict[str, Any]:
    """Brax's env (reward, observation, done) on warp against on JAX: `steps` env steps, same starts and actions.

    No auto-reset (Brax's raw env), so the sums run past a `done` as the raw step does.
    """
    envs = {impl: brax_env(task, solver) for impl in ("jax", "warp")}
    warp = envs["warp"]
    mjx_warp.use_warp(warp, batch)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, warp.action_size), minval=-1.0, maxval=1.0)
    out = {}
    for impl, env in envs.items():
        def run(k, a, env=env):
            state = jax.vmap(env.reset)(k)
            last, rewards = jax.lax.scan(lambda s, x: (jax.vmap(env.step)(s, x), s.reward), state, a)
            return rewards.sum(0), last.obs, last.done

        ret, obs, done = jax.jit(run)(keys, acts)
        out[impl] = dict(returns=np.asarray(ret).tolist(), obs=np.asarray(obs), done=np.asarray(done).tolist())
    ret_j, ret_w = (np.asarray(out[i]["returns"]) for i in ("jax", "warp"))
    return dict(task=task, batch=batch, steps=steps, returns_jax=ret_j.tolist(), returns_warp=ret_w.tolist(),
                max_rel_return=float(np.max(np.abs(ret_w - ret_j) / np.maximum(np.abs(ret_j), 1e-6))),
                max_abs_obs=float(np.max(np.abs(out["warp"]["obs"] - out["jax"]["obs"]))),
                same_done=out["jax"]["done"] == out["warp"]["done"])  # fmt: skip


def fidelity(rows: list[dict]) -> dict[str, float] | None:
    """Relative change of the mean root x displacement after 1000 env steps: warp vs jax, and jax's chaos."""
    got = {r["impl"]: r["x_after_1000"] for r in rows if "x_after_1000" in r}
    if "jax" not in got:
        return None
    base = float(np.mean(got["jax"]["start"]))

    def rel(xs):
        return abs(float(np.mean(xs)) - base) / max(abs(base), 1e-9)

    out = {"jax_mean_x": base, "chaos_1e-6": rel(got["jax"]["perturbed"])}
    if "warp" in got:
        out["warp_vs_jax"] = rel(got["warp"]["start"])
        out["warp_mean_x"] = float(np.mean(got["warp"]["start"]))
    return out


def render(report: dict[str, Any]) -> str:
    lines = ["# MuJoCo Warp against MJX (JAX): raw env step", "", report["env"], "",
             "Solver (iterations, line-search iterations): " + ", ".join(
                 f"{t} {e['opt_iterations']}/{e['opt_ls_iterations']}" for t, e in report["tasks"].items()), "",
             "| task | impl | batch | ms per env step | env steps/s | compile s |", "|---|---|---|---|---|---|"]  # fmt: skip
    for task, entry in report["tasks"].items():
        for r in entry["rows"]:
            lines.append(f"| {task} | {r['impl']} | {r['batch']} | {r['ms_per_env_step']:.3f} "
                         f"| {r['env_steps_per_s']:,.0f} | {r['compile_s']:.1f} |")  # fmt: skip
        for impl, why in entry.get("missing", {}).items():
            lines.append(f"| {task} | {impl} | — | not timed: {why} | | |")
    lines += ["", f"Fidelity: mean root x displacement after {FIDELITY_STEPS} env steps, relative change", "",
              "| task | jax mean x | warp vs jax | jax vs jax from a 1e-6 perturbed start |", "|---|---|---|---|"]  # fmt: skip
    for task, entry in report["tasks"].items():
        f = entry.get("fidelity")
        if f:
            warp = f"{100 * f['warp_vs_jax']:.1f} %" if "warp_vs_jax" in f else "—"
            lines.append(f"| {task} | {f['jax_mean_x']:.3f} | {warp} | {100 * f['chaos_1e-6']:.1f} % |")
    checks = [(t, e["brax_check"]) for t, e in report["tasks"].items() if "brax_check" in e]
    if checks:
        lines += ["", "Brax's env on warp (`mjx_warp.pipeline`) against on JAX, batch 4, same starts and actions, no auto-reset",
                  "", "| task | env steps | max relative return difference | max obs difference | same done |",
                  "|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {t} | {c['steps']} | {c['max_rel_return']:.2e} | {c['max_abs_obs']:.2e} | {c['same_done']} |"
                  for t, c in checks]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="halfcheetah,humanoid")
    ap.add_argument("--batches", default="1,1050")
    ap.add_argument("--impls", default="warp,jax")
    ap.add_argument("--steps", type=int, default=40, help="scan length T (divides 1000 for the fidelity run)")
    ap.add_argument("--fidelity-batch", type=int, default=1050, help="batch of the 1000-step run (0: none)")
    ap.add_argument("--brax-check", type=int, default=0, metavar="T",
                    help="also run Brax's env (reward, obs) on warp against JAX for T env steps at batch 4")
    ap.add_argument("--mjx-solver", default=None, metavar="IT,LS",
                    help="solver and line-search iterations for every task (default: Brax's own)")
    ap.add_argument("--out", default="results/warp")
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    impls = args.impls.split(",")
    if FIDELITY_STEPS % args.steps:
        ap.error(f"--steps {args.steps} must divide {FIDELITY_STEPS}")
    if bad := [i for i in impls if i not in ("warp", "jax")]:
        ap.error(f"--impls: {bad} not in warp, jax")
    solver = tuple(int(v) for v in args.mjx_solver.split(",")) if args.mjx_solver else None
    if solver is not None and (len(solver) != 2 or min(solver) < 1):
        ap.error(f"--mjx-solver {args.mjx_solver!r}: two integers >= 1, IT,LS")
    os.makedirs(args.out, exist_ok=True)
    why_not_warp = warp_available() if "warp" in impls else None
    dev = jax.devices()[0]
    versions = ", ".join(f"{k} {v}" for k, v in results.package_versions().items())
    warp_version = "not installed" if why_not_warp or "warp" not in impls else __import__("warp").config.version
    report: dict[str, Any] = {"env": f"{dev.device_kind} ({dev.platform}), {time.strftime('%Y-%m-%d')}; {versions}, "
                                     f"warp-lang {warp_version}", "tasks": {}}  # fmt: skip
    for task in args.tasks.split(","):
        entry = report["tasks"][task] = {"rows": [], "missing": {}}
        model, n_frames = brax_model(task, solver)
        entry.update(n_frames=n_frames, **{f"opt_{n}": int(getattr(model.opt, n)) for n in mjx_warp.SOLVER_OPTIONS})
        for batch in batches:
            for impl in impls:
                if impl == "warp" and why_not_warp:
                    entry["missing"]["warp"] = why_not_warp
                    continue
                try:
                    row = time_impl(model, impl, batch, n_frames, args.steps, args.fidelity_batch)
                except Exception as err:  # noqa: BLE001 - a failing row is reported, the others still run
                    entry["missing"][f"{impl} @ {batch}"] = f"{type(err).__name__}: {err}"[:400]
                    traceback.print_exc()
                    continue
                entry["rows"].append(row)
                print(task, {k: v for k, v in row.items() if k != "x_after_1000"}, flush=True)
                results.atomic_write_json(os.path.join(args.out, "warp_latency.json"), report)
        entry["fidelity"] = fidelity(entry["rows"])
        if args.brax_check and not why_not_warp and "warp" in impls:
            entry["brax_check"] = brax_returns(task, 4, args.brax_check, solver)
            print(task, "brax env on warp vs jax:", {k: v for k, v in entry["brax_check"].items()
                                                     if k.startswith(("max", "same"))}, flush=True)  # fmt: skip
        results.atomic_write_json(os.path.join(args.out, "warp_latency.json"), report)
    with open(os.path.join(args.out, "warp_latency.md"), "w") as f:
        f.write(render(report))
    print(render(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
