#!/usr/bin/env python3
"""Our PPO against Brax's PPO: learning curves on one task, the same configuration and env-step budget.

  python benchmarks/learning_vs_brax.py --task halfcheetah --out DIR [--steps 1e7] [--seeds 3] [--num-evals 11]
      [--trainers ours,brax] [--deadline SECONDS] [--envs 2048 --unroll 20 --batch 512 --minibatches 32 --epochs 4]
      [--eval-envs 128 --eval-steps 1000] [--entropy-cost 1e-2] [--ours-kl-threshold X] [--ours-init-std S] [--force]

Both trainers run Brax's massively parallel configuration (`bench.BraxConfig`): `--envs` envs, unroll
`--unroll`, `--batch` trajectories x `--minibatches` minibatches, `--epochs` updates per batch, GAE
lambda 0.95, gamma 0.97, learning rate 3e-4, 64-64 tanh networks, observations normalised, no reward
scaling.

(a) Brax's own PPO (`brax.training.agents.ppo.train`), one call per seed (it has no vmap over seeds), with
    `normalize_observations=True`, `episode_length=--eval-steps` (1000), `entropy_cost=--entropy-cost`
    (1e-2, the value Brax's training notebook gives ant; it gives halfcheetah 1e-3, with gamma 0.95 and 8
    updates per batch; `ppo.train`'s default is 1e-4), and Brax's defaults for the rest:
    `clipping_epsilon=0.3`, `vf_loss_coefficient=0.5`, `normalize_advantage=True`, no gradient clipping,
    `bootstrap_on_timeout=False`, `reward_scaling=1`, a tanh-squashed Gaussian policy.  Where jax has no
    `jax.device_put_replicated` (gone in 0.11) it is shimmed by `bench.replicate_for_pmap` while Brax runs.
(b) Ours (`train.make_trainer`): `StaticConfig(num_envs=--envs, rollout_length=batch*minibatches*unroll/envs,
    num_minibatches=--minibatches, epochs=--epochs)`, so one iteration collects the transitions of one Brax
    training step (327,680 at the defaults: rollout 160) in minibatches of the same size;
    `hparams("ppo", gamma_critic=0.97, gae_lambda=0.95, lr_actor=3e-4, critic_lr_ratio=1.0)`. The rest is the
    paper's: clip epsilon 0.2, the KL gate (actor step skipped above 1.5 x 0.01), no entropy bonus, MC-return
    critic targets, the time feature and a true terminal at step 1000, actions clipped to the control range
    by the env, MJX's line search in chunks and the start pool (the defaults; same physics). All seeds are
    one `vmap`ped program, compiled ahead (its compile timed apart). Two switches make ours an A/B of one
    paper choice each: `--ours-kl-threshold 1e9` (no KL gate) and `--ours-init-std S` (the policy's std starts at
    S instead of softplus(0) = 0.693; each point records the mean `policy_std`). The initial std sets the
    control cost of exploring: on ant, clip(N(0, 0.693^2)) costs 1.45 per step against a healthy reward of 1, so
    being alive is a loss and ending an episode early pays; Brax's tanh(N(0, 0.694^2)) costs 1.07.

Evaluation, the same for both: the deterministic policy on `--eval-envs` envs for `--eval-steps` steps, each
env's first episode (Brax: its `Evaluator` through `progress_fn`, `deterministic_eval=True`; ours:
`discount_jax.evaluate`), at the env-step counts Brax's `num_evals` gives: step 0, then every
`ceil(steps / ((num_evals - 1) * steps_per_iteration))` iterations, `num_evals - 1` times (so the run has at
least `--steps` steps).

Writes into `--out`, atomically, as it goes: `TASK.json` (every eval point: trainer, seed, steps, return,
wall time; the configuration, the device, versions, per-trainer timings), `TASK.csv` (the points) and
`TASK.png` (return against env steps, mean and per-seed range per trainer, and against wall time), rewritten
after every eval point; and `TASK-TRAINER.json` once that trainer has finished (or stopped: its `status`).
`--deadline` stops starting new work (a trainer, a Brax seed, one of our chunks of iterations, a Brax epoch)
once that many seconds have passed since the start; what finished is kept.  `--task probe --trainers ours`
runs the whole script on the probe chain in seconds on a CPU (a check of the script, not a comparison).

Wall times: ours `trace_s` and `compile_s` (its init, chunk and evaluation programs, traced in turn and
compiled concurrently) apart from `run_s` (everything after them); Brax's first training epoch and its
first two evaluations (their inputs are sharded differently on jax 0.11) include their compiles, so
`warm_s` estimates its time without them as `epochs x fastest epoch + evals x fastest eval` (an upper
bound where every evaluation compiled, as with `--num-evals 2`).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import contextlib
import dataclasses
import functools
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # bench.py beside this script
import bench  # noqa: E402
from discount_jax import envs, results  # noqa: E402
from discount_jax import config as cfg  # noqa: E402
from discount_jax.evaluate import make_evaluator  # noqa: E402
from discount_jax.train import make_trainer  # noqa: E402

TRAINERS = ("ours", "brax")
LEARNING_RATE = 3e-4
HIDDEN = (64, 64)


class DeadlineReached(Exception):
    """Raised from Brax's `progress_fn` to stop it starting its next training epoch."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """One comparison: the shared shapes, the budget and the evaluation."""

    task: str
    shapes: bench.BraxConfig
    steps: int  # requested env steps; the run has `total_steps` >= steps
    seeds: tuple[int, ...]
    num_evals: int
    eval_envs: int
    eval_steps: int
    entropy_cost: float
    backend: str = "mjx"
    kl_threshold: float = 1.5 * 0.01  # ours: the KL gate (the paper's PPO; a large value turns it off)
    init_std: float | None = None  # ours: the policy's initial std (None: the paper's softplus(0) = 0.693)

    @property
    def chunks(self) -> int:
        """Brax's `num_evals_after_init`: training epochs between evaluations."""
        return max(self.num_evals - 1, 1)

    @property
    def iterations_per_chunk(self) -> int:
        """Brax's `num_training_steps_per_epoch`."""
        return math.ceil(self.steps / (self.chunks * self.shapes.steps_per_iteration))

    @property
    def total_steps(self) -> int:
        return self.chunks * self.iterations_per_chunk * self.shapes.steps_per_iteration

    @property
    def eval_at(self) -> list[int]:
        """Env steps of the evaluations (step 0 only where Brax evaluates there: num_evals > 1)."""
        every = self.iterations_per_chunk * self.shapes.steps_per_iteration
        return ([0] if self.num_evals > 1 else []) + [every * (k + 1) for k in range(self.chunks)]


def check_plan(plan: Plan, trainers: tuple[str, ...]) -> None:
    """Clear errors for what the trainers cannot run (the probe task is ours only: a quick check of the script)."""
    if plan.init_std is not None and not (math.isfinite(plan.init_std) and plan.init_std > 0):
        raise ValueError(f"--ours-init-std must be a finite number > 0, got {plan.init_std}")
    if plan.task not in envs.TASKS:
        raise ValueError(f"--task {plan.task!r} is not a task; allowed: {', '.join(envs.MUJOCO_TASKS)}")
    if "brax" in trainers and plan.task not in envs.MUJOCO_TASKS:
        raise ValueError(f"--task {plan.task!r} is ours only (--trainers ours); Brax's PPO needs a MuJoCo task: "
                         f"{', '.join(envs.MUJOCO_TASKS)}")
    s = plan.shapes
    for name, value in (("--steps", plan.steps), ("--num-evals", plan.num_evals), ("--eval-envs", plan.eval_envs),
                        ("--eval-steps", plan.eval_steps), ("--envs", s.num_envs), ("--unroll", s.unroll_length),
                        ("--batch", s.batch_size), ("--minibatches", s.num_minibatches),
                        ("--epochs", s.updates_per_batch)):  # fmt: skip
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if not plan.seeds:
        raise ValueError("--seeds must be >= 1")
    if s.steps_per_iteration % s.num_envs:
        raise ValueError(f"--batch x --minibatches x --unroll = {s.steps_per_iteration} must be a multiple of "
                         f"--envs = {s.num_envs} (Brax's condition; ours rolls out that many steps / envs per env)")


# ------------------------------------------------------------------ recording


class Recorder:
    """Every eval point of one task, written to `out` after each one (atomically)."""

    def __init__(self, out: Path, plan: Plan, args: dict[str, Any]):
        self.out, self.plan, self.records = out, plan, []
        self.trainers: dict[str, dict[str, Any]] = {}
        self.start = time.perf_counter()
        self.header = {"task": plan.task, "args": args, "plan": {**dataclasses.asdict(plan),
                       "steps_per_iteration": plan.shapes.steps_per_iteration, "ours_rollout_length":
                       plan.shapes.rollout_length, "total_steps": plan.total_steps, "eval_at": plan.eval_at},
                       "device": results.device_description(), "versions": results.package_versions(),
                       "compilation_cache_dir": os.environ.get("JAX_COMPILATION_CACHE_DIR"),
                       "configuration": configuration_notes(plan)}  # fmt: skip

    def point(self, record: dict[str, Any]) -> None:
        self.records.append({"task": self.plan.task, **record})
        self.write()
        self.plot()

    def trainer(self, name: str, **info: Any) -> None:
        self.trainers.setdefault(name, {}).update(info)
        self.write()

    def finish(self, name: str, status: str) -> None:
        """`TASK-TRAINER.json`: that trainer's points and timings, written once it has stopped."""
        self.trainer(name, status=status)
        mine = [r for r in self.records if r["trainer"] == name]
        results.atomic_write_json(self.out / f"{self.plan.task}-{name}.json",
                                  {**self.header, "trainer": name, **self.trainers[name], "records": mine})
        self.plot()

    def write(self) -> None:
        results.atomic_write_json(self.out / f"{self.plan.task}.json", {**self.header, "trainers": self.trainers,
                                  "records": self.records, "elapsed_s": time.perf_counter() - self.start})  # fmt: skip
        table = pd.DataFrame(self.records, columns=CSV_COLUMNS) if self.records else pd.DataFrame(columns=CSV_COLUMNS)
        results.atomic_write_table(self.out / f"{self.plan.task}.csv", table[CSV_COLUMNS])

    def plot(self) -> None:
        results.atomic_write_bytes(self.out / f"{self.plan.task}.png", render_png(self.records, self.plan))


CSV_COLUMNS = ["task", "trainer", "seed", "steps", "return", "return_std", "episode_length", "wall_s", "train_s",
               "eval_s", "seeds_in_program"]  # fmt: skip


def _finite(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def configuration_notes(plan: Plan) -> dict[str, Any]:
    s = plan.shapes
    return {
        "shared": {"num_envs": s.num_envs, "unroll_length": s.unroll_length, "batch_size": s.batch_size,
                   "num_minibatches": s.num_minibatches, "updates_per_batch": s.updates_per_batch,
                   "gae_lambda": s.gae_lambda, "discounting": s.discounting, "learning_rate": LEARNING_RATE,
                   "hidden_sizes": list(HIDDEN), "eval": f"deterministic, {plan.eval_envs} envs x {plan.eval_steps} "
                   "steps, first episode"},  # fmt: skip
        "brax": {**brax_options(plan, 0), "seed": "per run", "relies_on_defaults": BRAX_DEFAULTS},
        "ours": {"static": "StaticConfig(num_envs, rollout_length=steps_per_iteration / num_envs, num_minibatches, "
                 "epochs=updates_per_batch)", "hparams": {**OURS_HPARAMS, "kl_threshold": plan.kl_threshold},
                 "init_std": plan.init_std or "softplus(0) = 0.693 (the paper's)",
                 "paper_choices": "clip epsilon 0.2, KL gate (kl_threshold; the paper's PPO: 1.5 x 0.01), no entropy "
                 "bonus, MC-return critic target, time feature, terminal at 1000, actions clipped to [-1, 1], "
                 "chunked line search and start pool (defaults)"},  # fmt: skip
    }


BRAX_DEFAULTS = {"clipping_epsilon": 0.3, "vf_loss_coefficient": 0.5, "normalize_advantage": True,
                 "max_grad_norm": None, "bootstrap_on_timeout": False, "action_repeat": 1,
                 "policy": "tanh-squashed Gaussian (make_ppo_networks)"}  # fmt: skip
OURS_HPARAMS = dict(gamma_critic=0.97, gae_lambda=0.95, lr_actor=LEARNING_RATE, critic_lr_ratio=1.0)


# ------------------------------------------------------------------ (a) Brax's PPO


@contextlib.contextmanager
def brax_shim():
    """`jax.device_put_replicated` (gone in jax 0.11) as `bench.replicate_for_pmap` while Brax trains."""
    shimmed = not hasattr(jax, "device_put_replicated")
    if shimmed:
        jax.device_put_replicated = bench.replicate_for_pmap
    try:
        yield shimmed
    finally:
        if shimmed:
            del jax.device_put_replicated


def brax_options(plan: Plan, seed: int) -> dict[str, Any]:
    """The keyword arguments of `ppo.train` other than the env, the networks and the callback."""
    s = plan.shapes
    return dict(num_timesteps=plan.steps, num_evals=plan.num_evals, episode_length=plan.eval_steps,
                num_envs=s.num_envs, unroll_length=s.unroll_length, batch_size=s.batch_size,
                num_minibatches=s.num_minibatches, num_updates_per_batch=s.updates_per_batch,
                discounting=s.discounting, gae_lambda=s.gae_lambda, learning_rate=LEARNING_RATE,
                entropy_cost=plan.entropy_cost, reward_scaling=1.0, normalize_observations=True,
                num_eval_envs=plan.eval_envs, deterministic_eval=True, seed=seed)  # fmt: skip


def run_brax_seed(plan: Plan, seed: int, on_point: Callable[[dict], None], deadline_at: float) -> dict[str, Any]:
    """One seed of Brax's PPO; each evaluation goes to `on_point` as it comes.

    Returns the seed's timings: `wall_s` (everything, compiles included), `train_s` and `eval_total_s`
    (Brax's own `training/walltime` and `eval/walltime`), per-epoch and per-eval seconds, and `warm_s`.
    Past `deadline_at` (a `perf_counter` time) it stops after the next evaluation (`stopped`).
    """
    from brax import envs as brax_envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    network = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=HIDDEN,
                                value_hidden_layer_sizes=HIDDEN)  # fmt: skip
    epochs: list[float] = []
    evals: list[float] = []
    start = time.perf_counter()
    last_train = [0.0]

    def progress(step: int, metrics: dict) -> None:
        now = time.perf_counter()
        train_s = float(metrics.get("training/walltime", 0.0))
        if step > 0:
            epochs.append(train_s - last_train[0])
            last_train[0] = train_s
        evals.append(float(metrics["eval/epoch_eval_time"]))
        on_point({"trainer": "brax", "seed": seed, "steps": int(step), "return": _finite(metrics["eval/episode_reward"]),
                  "return_std": _finite(metrics["eval/episode_reward_std"]),
                  "episode_length": _finite(metrics["eval/avg_episode_length"]), "wall_s": now - start,
                  "train_s": train_s, "eval_s": evals[-1], "seeds_in_program": 1})  # fmt: skip
        if now > deadline_at and step < plan.total_steps:
            raise DeadlineReached(f"deadline after {step} steps")

    stopped = None
    with brax_shim() as shimmed, jax.numpy_rank_promotion("allow"):
        try:
            ppo.train(environment=brax_envs.get_environment(plan.task, backend=plan.backend), network_factory=network,
                      progress_fn=progress, **brax_options(plan, seed))  # fmt: skip
        except DeadlineReached as why:
            stopped = str(why)
    wall = time.perf_counter() - start
    warm = len(epochs) * min(epochs, default=0.0) + len(evals) * min(evals, default=0.0)
    return {"wall_s": wall, "train_s": sum(epochs), "eval_total_s": sum(evals), "epoch_s": epochs, "eval_s": evals,
            "warm_s": warm, "compile_and_setup_s": wall - warm, "shim_device_put_replicated": shimmed,
            "warm_steps_per_s": plan.iterations_per_chunk * plan.shapes.steps_per_iteration / min(epochs)
            if epochs else None, "stopped": stopped}  # fmt: skip


# ------------------------------------------------------------------ (b) ours


def ours_static(plan: Plan) -> cfg.StaticConfig:
    s = plan.shapes
    return cfg.StaticConfig(task=plan.task, env=envs.EnvConfig(backend=plan.backend), num_envs=s.num_envs,
                            rollout_length=s.rollout_length, total_steps=plan.total_steps,
                            num_minibatches=s.num_minibatches, epochs=s.updates_per_batch, hidden_sizes=HIDDEN)  # fmt: skip


def with_initial_std(actor_params: dict, std: float) -> dict:
    """The actor's parameters with every std `softplus(rho)` (policy and aux head) set to `std`."""
    rho = float(np.log(np.expm1(std)))  # softplus^-1
    params = dict(actor_params["params"])
    for name in ("rho", "aux_rho"):
        params[name] = jnp.full_like(params[name], rho)
    return {**actor_params, "params": params}


def run_ours(plan: Plan, on_point: Callable[[dict], None], on_info: Callable[..., None],
             deadline_at: float) -> dict[str, Any]:  # fmt: skip
    """All seeds of ours in one vmapped program: init, then chunks of iterations with an evaluation after each."""
    start = time.perf_counter()
    static = ours_static(plan)
    trainer = make_trainer(static)
    evaluate = make_evaluator(static, num_envs=plan.eval_envs, episode_length=plan.eval_steps)
    hp = cfg.as_arrays(cfg.hparams("ppo", **OURS_HPARAMS, kl_threshold=plan.kl_threshold))
    seed_keys = [jax.random.split(jax.random.PRNGKey(seed)) for seed in plan.seeds]  # (key_train, key_eval) each
    key_train = np.stack([np.asarray(k[0]) for k in seed_keys])
    key_eval = np.stack([np.asarray(k[1]) for k in seed_keys])
    n = plan.iterations_per_chunk

    init = jax.jit(jax.vmap(trainer.init, (None, 0)))
    chunk = jax.jit(jax.vmap(lambda s, h: trainer.run_iterations(s, h, n), (0, None)), donate_argnums=0)
    evaluate_all = jax.jit(jax.vmap(evaluate))
    init_lowered = init.lower(hp, key_train)
    state_shape = init_lowered.out_info
    lowered = {"init": init_lowered, "chunk": chunk.lower(state_shape, hp),
               "evaluate": evaluate_all.lower(state_shape, key_eval)}  # fmt: skip
    trace_s = time.perf_counter() - start

    def compile_one(item):
        name, low = item
        t = time.perf_counter()
        return name, low.compile(), time.perf_counter() - t

    compile_start = time.perf_counter()
    with futures.ThreadPoolExecutor(len(lowered)) as pool:  # XLA compiles release the GIL
        compiled = {name: (program, s) for name, program, s in pool.map(compile_one, lowered.items())}
    compile_s = time.perf_counter() - compile_start
    on_info(trace_s=trace_s, compile_s=compile_s, program_compile_s={k: v[1] for k, v in compiled.items()},
            seeds_in_program=len(plan.seeds), iterations_per_chunk=n, static=dataclasses.asdict(static))
    init_c, chunk_c, evaluate_c = (compiled[k][0] for k in ("init", "chunk", "evaluate"))

    run_start = time.perf_counter()
    state = init_c(hp, key_train)
    if plan.init_std is not None:
        state = state.replace(actor_params=with_initial_std(state.actor_params, plan.init_std))
    state = jax.block_until_ready(state)
    train_s, eval_total_s, chunk_s, eval_s = 0.0, 0.0, [], []
    stopped, train_return = None, [None] * len(plan.seeds)
    gate = {"actor_skip_fraction": [None] * len(plan.seeds), "approx_kl": [None] * len(plan.seeds)}

    def evaluation(index: int, steps: int) -> None:
        nonlocal eval_total_s
        t = time.perf_counter()
        keys = jax.vmap(jax.random.fold_in, (0, None))(key_eval, index)
        metrics = jax.device_get(evaluate_c(state, keys))
        eval_s.append(time.perf_counter() - t)
        eval_total_s += eval_s[-1]
        policy_std = np.asarray(jax.nn.softplus(state.actor_params["params"]["rho"])).mean(axis=-1)
        now = time.perf_counter()
        for i, seed in enumerate(plan.seeds):
            on_point({"trainer": "ours", "seed": seed, "steps": steps, "return": _finite(metrics["mean_return"][i]),
                      "return_std": _finite(metrics["std_return"][i]),
                      "episode_length": _finite(metrics["mean_length"][i]), "wall_s": now - start,
                      "run_s": now - run_start, "train_s": train_s, "eval_s": eval_s[-1],
                      "train_episode_return": train_return[i], "seeds_in_program": len(plan.seeds),
                      "policy_std": _finite(policy_std[i]),
                      **{name: values[i] for name, values in gate.items()}})  # fmt: skip

    points = plan.eval_at
    if points[0] == 0:
        evaluation(0, 0)
        points = points[1:]
    for index, steps in enumerate(points, start=1):
        if time.perf_counter() > deadline_at:
            stopped = f"deadline after {steps - plan.iterations_per_chunk * plan.shapes.steps_per_iteration} steps"
            break
        t = time.perf_counter()
        state, metrics = chunk_c(state, hp)
        last = jax.device_get(metrics["episode_return"][:, -1])
        chunk_s.append(time.perf_counter() - t)
        train_s += chunk_s[-1]
        train_return = [_finite(x) for x in last]
        for name in gate:  # the chunk's mean per seed: how often the KL gate stopped the actor
            gate[name] = [_finite(x) for x in jax.device_get(metrics[name]).mean(axis=1)]
        evaluation(index, steps)
    run_s = time.perf_counter() - run_start
    done_steps = plan.iterations_per_chunk * plan.shapes.steps_per_iteration * len(chunk_s)
    return {"wall_s": time.perf_counter() - start, "run_s": run_s, "train_s": train_s, "eval_total_s": eval_total_s,
            "chunk_s": chunk_s, "eval_s": eval_s, "stopped": stopped,
            "steps_per_s_all_seeds": len(plan.seeds) * done_steps / train_s if train_s else None}  # fmt: skip


# ------------------------------------------------------------------ the figure


def render_png(records: list[dict[str, Any]], plan: Plan) -> bytes:
    """Eval return against env steps (mean over seeds, min-max range, each seed) and against wall time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from discount_jax.plots import format_steps

    fig = Figure(figsize=(10, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    by_steps, by_wall = fig.subplots(1, 2)
    labels = {"ours": "ours (paper's PPO, all seeds one program)", "brax": "Brax PPO (one call per seed)"}
    table = pd.DataFrame(records)
    for color, trainer in zip(("C0", "C1"), TRAINERS):
        rows = table[table["trainer"] == trainer] if len(table) else table
        rows = rows.dropna(subset=["return"]) if len(rows) else rows
        if not len(rows):
            continue
        curve = rows.groupby("steps")["return"].agg(["mean", "min", "max", "count"]).reset_index()
        by_steps.plot(curve["steps"], curve["mean"], color=color, lw=2,
                      label=f"{labels[trainer]}, {rows['seed'].nunique()} seeds")  # fmt: skip
        by_steps.fill_between(curve["steps"], curve["min"], curve["max"], color=color, alpha=0.2, lw=0)
        for _, seed_rows in rows.groupby("seed"):
            by_steps.plot(seed_rows["steps"], seed_rows["return"], color=color, lw=0.6, alpha=0.6)
            by_wall.plot(seed_rows["wall_s"], seed_rows["return"], color=color, lw=0.8, marker=".")
        by_wall.plot([], [], color=color, label=labels[trainer])
    by_steps.xaxis.set_major_formatter(format_steps)
    by_steps.set(xlabel="env steps", ylabel=f"eval return ({plan.eval_envs} envs, deterministic)", title=plan.task)
    by_wall.set(xlabel="wall s since the trainer call began (ours: one call for all seeds; compiles included)",
                ylabel="eval return",
                title=f"{plan.task}: per seed against wall time")  # fmt: skip
    for ax in (by_steps, by_wall):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


# ------------------------------------------------------------------ main


def run_task(plan: Plan, trainers: tuple[str, ...], out: Path, args: dict[str, Any], deadline_at: float,
             log: Callable[[str], None] = print) -> Recorder:  # fmt: skip
    """Every trainer on one task, in the order given; each one's failure is recorded and the next runs."""
    rec = Recorder(out, plan, args)
    rec.write()

    def point(record: dict) -> None:
        rec.point(record)
        log(f"{plan.task} {record['trainer']} seed {record['seed']} steps {record['steps']:,}: return "
            f"{record['return']} (wall {record['wall_s']:.1f} s)")

    for trainer in trainers:
        seeds = plan.seeds
        if time.perf_counter() > deadline_at:
            rec.finish(trainer, "skipped: deadline")
            log(f"{plan.task} {trainer}: skipped (deadline)")
            continue
        status = "complete"
        try:
            if trainer == "ours":
                info = run_ours(plan, point, lambda **kw: rec.trainer("ours", **kw), deadline_at)
                rec.trainer("ours", **info)
                status = "stopped: " + info["stopped"] if info["stopped"] else status
            else:
                runs = []
                for seed in seeds:
                    if time.perf_counter() > deadline_at:
                        status = f"stopped: deadline before seed {seed}"
                        break
                    runs.append({"seed": seed, **run_brax_seed(plan, seed, point, deadline_at)})
                    rec.trainer("brax", seeds=runs, wall_s=sum(r["wall_s"] for r in runs),
                                warm_s=sum(r["warm_s"] for r in runs))  # fmt: skip
                    if runs[-1]["stopped"]:
                        status = f"stopped: seed {seed}: {runs[-1]['stopped']}"
                        break
        except Exception as error:  # noqa: BLE001 - keep the other trainer's results
            status = f"error: {type(error).__name__}: {error}"
        rec.finish(trainer, status)
        log(f"{plan.task} {trainer}: {status}")
    return rec


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="halfcheetah",
                    help="comma-separated MuJoCo tasks, run one after the other (probe: ours only, a quick check)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--steps", type=float, default=1e7, help="env steps per run (rounded up as Brax rounds them)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 (from --seed-base)")
    ap.add_argument("--seed-base", type=int, default=0)
    ap.add_argument("--num-evals", type=int, default=11, help="Brax's num_evals: step 0 and num_evals - 1 more")
    ap.add_argument("--trainers", default="ours,brax", help="comma-separated, in order: ours, brax")
    ap.add_argument("--deadline", type=float, default=1e9, help="seconds after which no new work starts")
    ap.add_argument("--envs", type=int, default=2048)
    ap.add_argument("--unroll", type=int, default=20)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--minibatches", type=int, default=32)
    ap.add_argument("--epochs", type=int, default=4, help="updates per batch")
    ap.add_argument("--eval-envs", type=int, default=128)
    ap.add_argument("--eval-steps", type=int, default=1000)
    ap.add_argument("--entropy-cost", type=float, default=1e-2, help="Brax's entropy_cost (ours has none)")
    ap.add_argument("--ours-kl-threshold", type=float, default=1.5 * 0.01,
                    help="our KL gate (default the paper's PPO's 1.5 x 0.01; e.g. 1e9 turns it off)")
    ap.add_argument("--ours-init-std", type=float, default=None,
                    help="our policy's initial std (default the paper's softplus(0) = 0.693; Brax's tanh-squashed "
                    "policy starts at 0.694 before the tanh)")
    ap.add_argument("--backend", default="mjx")
    ap.add_argument("--force", action="store_true", help="overwrite a task's earlier results in --out")
    ap.add_argument("--merge", nargs="+", type=Path, default=None, metavar="DIR",
                    help="merge the results of earlier calls (each DIR/TASK.json) into --out, and redraw")  # fmt: skip
    return ap.parse_args(argv)


def merge_runs(task: str, sources: list[Path], out: Path, force: bool = False) -> Path:
    """One task's results from several calls of this script (e.g. each Brax seed in its own process on one GPU)
    as one: `out/TASK.json` (every source's header and trainer timings, all eval points), `TASK.csv`, `TASK.png`."""
    loaded = [json.loads((Path(s) / f"{task}.json").read_text()) for s in sources]
    if (out / f"{task}.json").exists() and not force:
        raise FileExistsError(f"{out / (task + '.json')} exists; pass --force to overwrite it")
    records = [r for d in loaded for r in d["records"]]
    keys = {(r["trainer"], r["seed"], r["steps"]) for r in records}
    if len(keys) != len(records):
        raise ValueError(f"the sources {sources} hold the same (trainer, seed, steps) point twice")
    plan = loaded[0]["plan"]
    shapes = bench.BraxConfig(**{k: plan["shapes"][k] for k in ("num_envs", "unroll_length", "batch_size",
                                                                 "num_minibatches", "updates_per_batch")})  # fmt: skip
    merged_plan = Plan(task=task, shapes=shapes, steps=plan["steps"], seeds=tuple(sorted({r["seed"] for r in records})),
                       num_evals=plan["num_evals"], eval_envs=plan["eval_envs"], eval_steps=plan["eval_steps"],
                       entropy_cost=plan["entropy_cost"])  # fmt: skip
    results.atomic_write_json(out / f"{task}.json", {"task": task, "merged_from": [str(s) for s in sources],
                              "sources": [{k: v for k, v in d.items() if k != "records"} for d in loaded],
                              "records": records})  # fmt: skip
    table = pd.DataFrame(records)
    results.atomic_write_table(out / f"{task}.csv", table.reindex(columns=CSV_COLUMNS))
    results.atomic_write_bytes(out / f"{task}.png", render_png(records, merged_plan))
    return out / f"{task}.json"


def main(argv: list[str] | None = None) -> int:
    start = time.perf_counter()
    args = parse_args(argv)
    if args.merge:
        args.out.mkdir(parents=True, exist_ok=True)
        for task in args.task.split(","):
            print(f"wrote {merge_runs(task.strip(), args.merge, args.out, force=args.force)}")
        return 0
    deadline_at = start + args.deadline
    trainers = tuple(t.strip() for t in args.trainers.split(",") if t.strip())
    if not trainers or any(t not in TRAINERS for t in trainers):
        raise ValueError(f"--trainers {args.trainers!r}: want a comma-separated list of {', '.join(TRAINERS)}")
    if args.steps != int(args.steps):
        raise ValueError(f"--steps must be a whole number, got {args.steps}")
    shapes = bench.BraxConfig(num_envs=args.envs, unroll_length=args.unroll, batch_size=args.batch,
                              num_minibatches=args.minibatches, updates_per_batch=args.epochs)  # fmt: skip
    seeds = tuple(range(args.seed_base, args.seed_base + args.seeds)) if args.seeds >= 1 else ()
    plans = [Plan(task=task.strip(), shapes=shapes, steps=int(args.steps), seeds=seeds, num_evals=args.num_evals,
                  eval_envs=args.eval_envs, eval_steps=args.eval_steps, entropy_cost=args.entropy_cost,
                  kl_threshold=args.ours_kl_threshold, init_std=args.ours_init_std,
                  backend=args.backend) for task in args.task.split(",")]  # fmt: skip
    for plan in plans:
        check_plan(plan, trainers)
    args.out.mkdir(parents=True, exist_ok=True)
    for plan in plans:
        if (args.out / f"{plan.task}.json").exists() and not args.force:
            raise FileExistsError(f"{args.out / (plan.task + '.json')} exists; pass --force to overwrite it")
    recorded = vars(args) | {"out": str(args.out)}
    for plan in plans:
        print(f"{plan.task}: {plan.total_steps:,} steps per run ({plan.chunks} x {plan.iterations_per_chunk} "
              f"iterations of {plan.shapes.steps_per_iteration:,}), evaluations at {plan.eval_at}", flush=True)
        run_task(plan, trainers, args.out, recorded, deadline_at, log=lambda m: print(m, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
