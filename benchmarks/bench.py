"""The benchmark (`make bench`, or `python benchmarks/bench.py --out DIR`): our trainer against the MJX limit and against Brax's PPO, in one process.

For each task and run count R, side by side on one device:

(a) `raw`: the task's own step (Brax, no transforms), `vmap` over R inside a
    `lax.scan` of T steps with precomputed uniform random actions — the limit;
(a') `env`: our wrapped `Env.step` (time feature, limit, fresh auto-reset, flip);
(c) `rollout`: the trainer's rollout phase (policy, normaliser, episode
    statistics, batch targets), per env step; and `learn`: the update phase at
    the paper configuration (2048 transitions, 10 epochs x 32 minibatches of 64
    = 320 Adam steps for actor and critic), per iteration;
(b) the trainer's iteration at the paper configuration, composed from the two
    measured phases: `2048 * rollout_step + learn`; throughput
    `R * 2048 / iteration` env steps/s, counted as the paper counts them (one
    env per run, branch successors of TD-Ex not counted);
(d) compile time and (e) device memory (`Compiled.memory_analysis`) of the
    full one-iteration program `vmap(run_iterations)` at the paper
    configuration;
(f) Brax's PPO trainer at its massively parallel configuration against ours at
    the same configuration (many envs per run, GAE).

Every timing: compiled ahead (`lower().compile()`), one warm-up call, then the
median of `reps` calls each ended by `block_until_ready`.  A projection of the
whole paper's GPU-hours from the measured rates closes the report.  A preset's env is one `EnvConfig`
(its backend also that of Brax's own trainer (f)).  `main` is the command line: the env options are the
CLI's own flags (`cli.add_env_flags`), read back as `train` and `sweep` read them (`cli.env_config_from_args`).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import dataclasses
import datetime
import gzip
import sys
import threading
import time
from pathlib import Path
from queue import Queue
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout, for `python benchmarks/bench.py`
from discount_jax import cli  # noqa: E402
from discount_jax import config as cfg  # noqa: E402
from discount_jax import campaign, envs, experiment as exp_mod, merge, results  # noqa: E402
from discount_jax.envs import linesearch  # noqa: E402
from discount_jax.plan import STAGES, plan_stage, static_for  # noqa: E402
from discount_jax.train import make_trainer  # noqa: E402

PAPER_ROLLOUT, PAPER_MINIBATCHES, PAPER_EPOCHS = 2048, 32, 10


@dataclasses.dataclass(frozen=True)
class BraxConfig:
    """Brax PPO's usual massively parallel configuration (its MuJoCo examples), and ours to match it."""

    num_envs: int = 2048
    unroll_length: int = 20
    batch_size: int = 512  # Brax: trajectories of `unroll_length` per minibatch
    num_minibatches: int = 32
    updates_per_batch: int = 4  # epochs
    gae_lambda: float = 0.95
    discounting: float = 0.97

    @property
    def steps_per_iteration(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length

    @property
    def rollout_length(self) -> int:
        """Our per-env rollout length that collects the same transitions per iteration."""
        return self.steps_per_iteration // self.num_envs


@dataclasses.dataclass(frozen=True)
class Preset:
    """What one benchmark measures: tasks, run counts, program sizes, which optional parts, and our env."""

    tasks: tuple[str, ...]
    runs: tuple[int, ...]
    steps: int  # T: scan length of the stepping and rollout programs
    reps: int
    brax: BraxConfig | None
    learn: tuple[int, int, int] = (PAPER_ROLLOUT, PAPER_MINIBATCHES, PAPER_EPOCHS)
    compile_runs: int | None = None  # R of the full-program compile (None: the largest R <= 150)
    compile_workers: int = 1
    brax_tasks: tuple[str, ...] = ("halfcheetah",)  # (f) costs two compiles of big programs per task
    full_program: bool = True  # (d, e): compile the full one-iteration program
    transition: bool = False  # (a''): also time `Env.transition`, our env step without its auto-reset
    env: envs.EnvConfig = envs.EnvConfig()  # our programs' env and the raw limit's task (the paper's by default)

    def values(self) -> dict[str, Any]:
        """The fields by name, the env's flat among them (what the report records)."""
        fields = dataclasses.asdict(self)
        del fields["env"]
        return {**fields, **self.env.values()}


PRESETS = {
    # What a 2-core CPU does in a few minutes.
    "cpu": Preset(tasks=("halfcheetah",), runs=(1, 8), steps=16, reps=2, brax=None),
    # The table on one GPU.
    "gpu": Preset(
        tasks=("halfcheetah", "ant", "humanoid"), runs=(1, 150, 1050), steps=32, reps=3, brax=BraxConfig(),
        compile_workers=8,
    ),
}


def _timed(compiled: Callable, args: tuple, reps: int) -> float:
    """Median seconds of `reps` calls after one warm-up call."""
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _compile(lowered) -> tuple[Any, float]:
    start = time.perf_counter()
    compiled = lowered.compile()
    return compiled, time.perf_counter() - start


def _memory(compiled) -> dict[str, float]:
    """Device bytes of a compiled program: arguments + outputs + temporaries - aliased."""
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
        return {"program_gib": total / 2**30, "temp_gib": m.temp_size_in_bytes / 2**30}
    except Exception:  # noqa: BLE001 - not every backend reports it
        return {}


def _hp_batch(runs: int, **options: Any) -> cfg.HParams:
    return cfg.stack_hparams([cfg.hparams("ppo", **options)] * runs)


def _keys(runs: int, seed: int = 0) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), runs)


# ------------------------------------------------------------------ the programs


def runs_chunked_linesearch(task: envs.Task) -> bool:
    """Whether `task`'s line search runs in chunks: chunks on and a cap above one chunk
    (`linesearch.chunked_linesearch` keeps MJX's own loop for a cap that fits in one)."""
    chunk = task.linesearch_chunk
    return bool(chunk) and int(task.brax_env.sys.opt.ls_iterations) > chunk


def per_world_map(env: envs.Env, fn: Callable, tree: Any) -> Any:
    """`jax.tree.map(fn, tree)` for a tree of env states, leaving warp's shared fields (the task's
    `per_world` / `with_shared`) as they are: how the programs slice their start states per R."""
    return env.task.with_shared(jax.tree.map(fn, env.task.per_world(tree)), tree)


class TaskPrograms:
    """The benchmark's programs of one task for any R <= `max_runs`.

    Start states, train states and the synthetic batch are made once at `max_runs` and
    sliced per R (each made program compiles a reset; doing it per R tripled the set-up).
    """

    def __init__(self, task: str, env: envs.EnvConfig, steps: int, learn: tuple[int, int, int], max_runs: int):
        rollout_length, minibatches, epochs = learn
        self.steps = steps
        self.trace_s: dict[int, float] = {}  # R -> seconds to trace and lower the full iteration program
        # On warp every program is sized for the largest R (its shared contact buffer; smaller R use part of it).
        warp = dict(warp_runs=max_runs) if env.mjx_impl == "warp" else {}
        short = cfg.StaticConfig(task=task, env=env, total_steps=steps, rollout_length=steps, num_minibatches=1,
                                 epochs=1, **warp)  # fmt: skip
        self.env = short.make_env()  # one env per run: the stepping programs' env is the trainer's
        paper = cfg.StaticConfig(task=task, env=env, total_steps=rollout_length, rollout_length=rollout_length,
                                 num_minibatches=minibatches, epochs=epochs, **warp)  # fmt: skip
        self.short_trainer, self.trainer = make_trainer(short), make_trainer(paper)
        keys, self.hp = _keys(max_runs), _hp_batch(max_runs)
        self.train_state = jax.jit(jax.vmap(self.trainer.init))(self.hp, keys)
        # The stepping programs start from the trainer's start states (one env per run): one compile
        # of a reset instead of three.
        self.env_state = per_world_map(self.env, lambda x: x[:, 0], self.train_state.env_state)
        self.sim = self.env_state.sim
        # The update phase runs on a batch of the paper's shape (its values do not change the work done).
        self.batch = _synthetic_batch(jax.eval_shape(jax.vmap(self.trainer.rollout), self.train_state, self.hp)[1])
        self.key_epochs = _keys(max_runs, 2)

    def programs(self, runs: int, full: bool, transition: bool = False) -> dict[str, tuple[Any, tuple]]:
        """(a) raw step, (a') our step, (c) rollout and learner phases, (d, e) the full iteration if `full`.

        With our line search on (the default), (a0) `mjx_loop` is the raw step with MJX's own loop, except
        where the task's cap fits in one chunk (ant, humanoid): there (a) already runs MJX's loop.
        `transition` adds (a''): our step without the auto-reset, which splits our env's cost over the
        raw step into the wrapper's own work and the reset's `conditional`.
        """
        env, head = self.env, lambda tree: per_world_map(self.env, lambda x: x[:runs], tree)  # noqa: E731
        actions = jax.random.uniform(jax.random.PRNGKey(1), (self.steps, runs, env.action_size), minval=-1.0,
                                     maxval=1.0)  # fmt: skip

        def stepping(step):
            return lambda state, acts: lax.scan(lambda s, a: (jax.vmap(step)(s, a), None), state, acts)[0]

        def brax_step(sim, action):  # Brax's step as MJX runs it, outside our line-search swap
            with jax.numpy_rank_promotion("allow"):
                return env.task.brax_env.step(sim, action)

        raw, mjx_loop = stepping(lambda s, a: env.task.step(s, a)[0]), stepping(brax_step)
        wrapped = stepping(env.step)

        sim, env_state, state, hp = head(self.sim), head(self.env_state), head(self.train_state), head(self.hp)
        batch, key_epochs = head(self.batch), head(self.key_epochs)
        learn_args = (state, state, batch, key_epochs, hp)
        programs = {
            "raw": (jax.jit(raw).lower(sim, actions), (sim, actions)),
            "env": (jax.jit(wrapped).lower(env_state, actions), (env_state, actions)),
            "rollout": (jax.jit(jax.vmap(self.short_trainer.rollout)).lower(state, hp), (state, hp)),
            "learn": (jax.jit(jax.vmap(self.trainer.learn)).lower(*learn_args), learn_args),
        }
        if transition:
            programs["transition"] = (jax.jit(stepping(env.transition)).lower(env_state, actions), (env_state, actions))
        if env.start_pool:  # one refill of every env's pool, forced: what a refill costs when it comes
            refill = lambda s: env.starts.refill(env.draw, jnp.float32(1.0), s.key, s.episode, s.pool)  # noqa: E731
            programs["refill"] = (jax.jit(jax.vmap(refill)).lower(env_state), (env_state,))
        if runs_chunked_linesearch(env.task):
            programs["mjx_loop"] = (jax.jit(mjx_loop).lower(sim, actions), (sim, actions))
        if full:
            iteration = jax.jit(jax.vmap(lambda s, h: self.trainer.run_iterations(s, h, 1)))
            start = time.perf_counter()
            programs["iteration"] = (iteration.lower(state, hp), (state, hp))
            self.trace_s[runs] = time.perf_counter() - start  # (d) is trace + compile, as a sweep pays it
        return programs


def _synthetic_batch(shapes):
    key = iter(jax.random.split(jax.random.PRNGKey(3), len(jax.tree.leaves(shapes))))

    def fill(s):
        if jnp.issubdtype(s.dtype, jnp.integer):
            return jnp.zeros(s.shape, s.dtype)
        return 0.1 * jax.random.normal(next(key), s.shape, s.dtype)

    batch = jax.tree.map(fill, shapes)
    return batch.replace(mask=jnp.ones_like(batch.mask), extra_mask=jnp.ones_like(batch.extra_mask))


def ours_at_brax_config(task: str, brax: BraxConfig, env: envs.EnvConfig, reps: int) -> dict[str, Any]:
    """Our trainer at Brax's configuration: `num_envs` envs, GAE, the same transitions and minibatches."""
    static = cfg.StaticConfig(
        task=task, env=env, num_envs=brax.num_envs, rollout_length=brax.rollout_length,
        total_steps=brax.steps_per_iteration, num_minibatches=brax.num_minibatches, epochs=brax.updates_per_batch,
    )  # fmt: skip
    trainer = make_trainer(static)
    hp = cfg.hparams("ppo", gamma_critic=brax.discounting, gae_lambda=brax.gae_lambda)
    state = jax.jit(trainer.init)(hp, jax.random.PRNGKey(0))
    compiled, compile_s = _compile(jax.jit(lambda s, h: trainer.run_iterations(s, h, 1)).lower(state, hp))
    seconds = _timed(compiled, (state, hp), reps)
    return {"steps_per_s": brax.steps_per_iteration / seconds, "iteration_s": seconds, "compile_s": compile_s}


BRAX_EPOCHS = 3  # Brax's first training epoch compiles; the steady state is the median of the others


def replicate_for_pmap(x: Any, devices: list) -> Any:
    """`jax.device_put_replicated` (gone in jax 0.11): `x` stacked once per device, sharded as pmap shards.

    The sharding matters: with the stack on one device (`SingleDeviceSharding`) Brax's pmapped training
    epoch compiled twice, once for these inputs and again for its own outputs (`NamedSharding` over the
    pmap axis "i"), and the second compile landed in the timed epoch.
    """
    sharding = NamedSharding(Mesh(np.array(devices), ("i",)), PartitionSpec("i"))
    return jax.device_put(jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x), sharding)


def brax_ppo(task: str, brax: BraxConfig, backend: str) -> dict[str, Any]:
    """Brax's own PPO (`brax.training.agents.ppo.train`), `BRAX_EPOCHS` training epochs of one iteration each.

    Networks are 64-64 like ours.  Steps/s is the median of Brax's own `training/sps` over the epochs after
    the first (which includes compilation); every epoch's is returned, so a recompile would show.  On jax
    >= 0.11, where `jax.device_put_replicated` is gone, it is shimmed by `replicate_for_pmap`.
    """
    import functools

    from brax import envs as brax_envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    shimmed = not hasattr(jax, "device_put_replicated")
    if shimmed:
        jax.device_put_replicated = replicate_for_pmap
    reports = []
    network = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(64, 64),
                                value_hidden_layer_sizes=(64, 64))  # fmt: skip
    start = time.perf_counter()
    try:
        with jax.numpy_rank_promotion("allow"):
            ppo.train(
                environment=brax_envs.get_environment(task, backend=backend),
                num_timesteps=BRAX_EPOCHS * brax.steps_per_iteration, num_evals=BRAX_EPOCHS + 1, run_evals=False,
                episode_length=1000, num_envs=brax.num_envs, unroll_length=brax.unroll_length,
                batch_size=brax.batch_size, num_minibatches=brax.num_minibatches,
                num_updates_per_batch=brax.updates_per_batch, discounting=brax.discounting,
                gae_lambda=brax.gae_lambda, normalize_observations=True, network_factory=network,
                progress_fn=lambda step, metrics: reports.append(dict(metrics)), seed=0,
            )  # fmt: skip
    finally:
        if shimmed:
            del jax.device_put_replicated
    total_s = time.perf_counter() - start
    sps = [float(r["training/sps"]) for r in reports if "training/sps" in r]
    return {"steps_per_s": float(np.median(sps[1:])) if len(sps) > 1 else float("nan"), "epoch_steps_per_s": sps,
            "epochs_timed": len(sps), "total_s": total_s, "shim_device_put_replicated": shimmed}  # fmt: skip


# ------------------------------------------------------------------ the benchmark


def run_bench(preset: Preset, *, deadline_s: float = 1e9, log=print, on_update: Callable[[dict], None] | None = None,
              hlo_dir: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Measures everything in `preset`; returns the report (also passed to `on_update` as it grows).

    `hlo_dir`: write each stepping program's optimised HLO there (gzip), to count its kernels offline.
    """
    start = time.perf_counter()
    report: dict[str, Any] = {
        "date": datetime.date.today().isoformat(), "device": results.device_description(),
        "versions": results.package_versions(), "preset": preset.values(), "backend": preset.env.backend,
        "rows": [], "compile": [], "brax": [],
    }  # fmt: skip
    left = lambda: deadline_s - (time.perf_counter() - start)  # noqa: E731
    update = lambda: on_update and on_update(report)  # noqa: E731
    compile_runs = preset.compile_runs or max([r for r in preset.runs if r <= 150] or [min(preset.runs)])
    full_at = {(t, compile_runs) for t in preset.tasks} if preset.full_program else set()
    if "humanoid" in preset.tasks and preset.full_program:
        full_at.add(("humanoid", max(preset.runs)))  # (e): the largest humanoid program must fit
    # A thread traces the programs in order and hands them to a pool of compilers (XLA compiles
    # release the GIL). Timing starts once every compile is done: a compile running beside a
    # timed program slows its kernel launches (measured: 40x on a 320-step learner phase).
    queue: Queue = Queue()
    pool = futures.ThreadPoolExecutor(preset.compile_workers)
    builders: dict[str, TaskPrograms] = {}
    # (d) is what a sweep pays for its program, which it compiles by itself: the full program waits for the
    # pool and compiles alone (beside other compiles its compile time says nothing about a sweep's).
    alone: list = []

    def produce() -> None:
        try:
            for task in preset.tasks:
                if left() < 0:  # tracing and compiling count against the deadline too
                    log(f"deadline: {task} and the tasks after it not traced")
                    break
                builder = TaskPrograms(task, preset.env, preset.steps, preset.learn, max(preset.runs))
                builders[task] = builder
                for runs in preset.runs:
                    progs = builder.programs(runs, (task, runs) in full_at, preset.transition)
                    for name, (lowered, args) in progs.items():
                        if name == "iteration":
                            alone.append((task, runs, name, args, lowered))
                            continue
                        queue.put((task, runs, name, args, pool.submit(_compile, lowered)))
                    log(f"traced {task} R={runs} ({time.perf_counter() - start:.0f} s)")
        except BaseException as error:  # noqa: BLE001 - re-raised in the timing thread
            queue.put(error)
        queue.put(None)

    producer = threading.Thread(target=produce, daemon=True)
    producer.start()
    jobs = []
    try:
        while (job := queue.get()) is not None:
            if isinstance(job, BaseException):
                raise job
            jobs.append(job)
        futures.wait([job[-1] for job in jobs])
    finally:
        pool.shutdown(cancel_futures=True)
    for task, runs, name, args, lowered in alone:
        compiled = futures.Future()
        compiled.set_result(_compile(lowered))
        jobs.append((task, runs, name, args, compiled))
    log(f"compiled {len(jobs)} programs ({time.perf_counter() - start:.0f} s)")
    timings: dict[tuple[str, int], dict[str, Any]] = {}
    for task, runs, name, args, future in jobs:
        program, compile_s = future.result()
        if hlo_dir is not None and name in ("raw", "env", "rollout"):
            text = program.as_text().encode()
            results.atomic_write_bytes(hlo_dir / f"{task}_R{runs}_{name}.hlo.txt.gz", gzip.compress(text))
        row = timings.setdefault((task, runs), {"task": task, "runs": runs,
                                                "start_pool": builders[task].env.start_pool})  # resolved
        row[f"{name}_compile_s"] = compile_s
        if name == "iteration":  # (d, e): compiled, not run (its rollout is 2048 sequential steps)
            trace_s = builders[task].trace_s[runs]
            report["compile"].append({"task": task, "runs": runs, "compile_s": compile_s, "trace_s": trace_s,
                                      "concurrent_compiles": 1, **_memory(program)})  # fmt: skip
            log(f"{task} R={runs} full iteration program: trace {trace_s:.1f} s, compile {compile_s:.1f} s, "
                f"{_memory(program)}")
            update()
            continue
        if left() < 0:
            row[f"{name}_skipped"] = "deadline"
            continue
        row[f"{name}_s"] = _timed(program, args, preset.reps)
        if name == "env":  # was the reset's `conditional` taken? Envs start at t = 0: t < T after T steps = reset
            out = program(*args)
            row["env_episodes_ended"] = int(jnp.sum(out.t != preset.steps))
            if out.pool is not None:  # did a refill come inside the timed steps?
                row["env_pool_refilled"] = bool(jnp.any(out.pool.first != args[0].pool.first))
        log(f"{task} R={runs} {name}: {row[f'{name}_s']:.4f} s (compile {compile_s:.1f} s)")
        if {"raw_s", "env_s", "rollout_s", "learn_s"} <= set(row) and row not in report["rows"]:
            report["rows"].append(row)
        if row in report["rows"]:
            _derive(row, preset)  # again when the optional (a0) arrives after the others
            update()
    # Say what the deadline left untimed rather than print an empty table.
    report["not_timed"] = [
        {"task": row["task"], "runs": row["runs"], "programs": sorted(k[: -len("_skipped")] for k in row
                                                                      if k.endswith("_skipped"))}
        for row in timings.values() if any(k.endswith("_skipped") for k in row)
    ]  # fmt: skip
    update()
    for task in preset.brax_tasks if preset.brax else ():
        if left() < 60:
            report["brax"].append({"task": task, "skipped": "deadline"})
            continue
        entry = {"task": task, **dataclasses.asdict(preset.brax)}
        entry["ours"] = ours_at_brax_config(task, preset.brax, preset.env, preset.reps)
        log(f"{task} ours at Brax's configuration: {entry['ours']['steps_per_s']:.0f} steps/s")
        update()
        try:
            entry["brax"] = brax_ppo(task, preset.brax, preset.env.backend)
            entry["ours_over_brax"] = entry["ours"]["steps_per_s"] / entry["brax"]["steps_per_s"]
        except Exception as error:  # noqa: BLE001 - report Brax's failure, keep our numbers
            entry["brax"] = {"error": f"{type(error).__name__}: {error}"}
        report["brax"].append(entry)
        update()
    try:
        report["peak_bytes_in_use"] = jax.devices()[0].memory_stats()["peak_bytes_in_use"]
    except Exception:  # noqa: BLE001 - the CPU reports no memory statistics
        pass
    report["projection"] = project_paper(report["rows"])
    report["bench_s"] = time.perf_counter() - start
    update()
    return report


def _derive(row: dict[str, Any], preset: Preset) -> dict[str, Any]:
    """Per-step latencies, throughputs and the composed paper iteration (b)."""
    steps, runs, rollout_length = preset.steps, row["runs"], preset.learn[0]
    for name in ("raw", "env", "rollout"):
        row[f"{name}_ms_per_step"] = 1e3 * row[f"{name}_s"] / steps
        row[f"{name}_steps_per_s"] = runs * steps / row[f"{name}_s"]
    row["learn_ms"] = 1e3 * row["learn_s"]
    iteration_s = rollout_length * row["rollout_s"] / steps + row["learn_s"]
    row["iteration_s"] = iteration_s
    row["trainer_steps_per_s"] = runs * rollout_length / iteration_s
    row["trainer_over_raw"] = row["trainer_steps_per_s"] / row["raw_steps_per_s"]
    if "refill_s" in row:  # one refill of every env's start pool
        row["refill_ms"] = 1e3 * row["refill_s"]
    if "transition_s" in row:  # (a''): our env step without its auto-reset
        row["transition_ms_per_step"] = 1e3 * row["transition_s"] / steps
    if "mjx_loop_s" in row:  # (a0): the raw step with MJX's own line-search loop
        row["mjx_loop_ms_per_step"] = 1e3 * row["mjx_loop_s"] / steps
        row["trainer_over_mjx_loop"] = row["trainer_steps_per_s"] / (runs * steps / row["mjx_loop_s"])
    return row


# ------------------------------------------------------------------ the projection


def _rates(rows: list[dict[str, Any]]) -> dict[str, dict[str, list]]:
    """Per measured task, the (R, seconds) points of a rollout step and of one learning phase."""
    rates: dict[str, dict[str, list]] = {}
    for row in rows:
        rates.setdefault(row["task"], {"step": [], "learn": []})
        rates[row["task"]]["step"].append((row["runs"], row["rollout_ms_per_step"] / 1e3))
        rates[row["task"]]["learn"].append((row["runs"], row["learn_s"]))
    # One R per task gives no slope: a 1080-run program would be priced as the measured R.
    return {task: r for task, r in rates.items() if len({runs for runs, _ in r["step"]}) >= 2}


def _program_hours(rates, task: str, runs: int, n_max: int, scale: exp_mod.Scale) -> float:
    """One program alone (`campaign.stage_seconds`), in hours; a task with neither rates nor a measured proxy
    borrows the first measured task's."""
    measured = task if task in rates or campaign.PROXY.get(task) in rates else next(iter(rates))
    return campaign.stage_seconds(rates, measured, runs, n_max, scale) / 3600


def project_paper(rows: list[dict[str, Any]], scale_name: str = "paper") -> dict[str, Any]:
    """GPU-hours of every figure of SPEC §6 at `scale`, each (task, stage) one program run alone.

    Stage time = iterations x (rollout_length x rollout step at R + learn at R),
    with TD-Ex's branch successors priced as an env batch of `R x (1 + N_max)`.
    Tasks need rows at two or more R.  Known approximations: FHTD's `h_max` critic
    heads (1024 for parameterisation 2) are priced as one head; one env per run.
    `merged` prices `discount-jax sweep all` (`merged_programs`) the same way.
    """
    scale = exp_mod.get_scale(scale_name)
    rates = _rates(rows)
    if not rates:
        return {}
    figures, total_h, longest = [], 0.0, 0.0
    for name in exp_mod.paper_experiments():
        experiment = exp_mod.load_experiment(name)
        hours = 0.0
        for task in experiment.tasks_at(scale_name):
            static = static_for(experiment, scale, task)
            for stage, runs in campaign.stage_runs(experiment, scale).items():
                program = _program_hours(rates, task, runs, static.n_max, scale)
                hours += program
                longest = max(longest, program)
        figures.append({"experiment": name, "gpu_hours": hours})
        total_h += hours
    programs = merged_programs(scale_name)
    for program in programs:
        program["gpu_hours"] = _program_hours(rates, program["task"], program["runs"], program["n_max"], scale)
    merged = {"programs": programs, "total_gpu_hours": sum(p["gpu_hours"] for p in programs),
              "longest_program_hours": max(p["gpu_hours"] for p in programs)}  # fmt: skip
    return {"scale": scale_name, "iterations": scale.total_steps // scale.rollout_length, "figures": figures,
            "total_gpu_hours": total_h, "longest_program_hours": longest, "merged": merged,
            "measured_tasks": sorted(rates), "proxies": campaign.PROXY}  # fmt: skip


def merged_programs(scale_name: str) -> list[dict[str, Any]]:
    """The programs of the paper's figures in one sweep at a scale: per (task, stage, shapes), its distinct runs.

    A final stage's learning rates are chosen by its search, so they are not known here:
    a configuration two experiments share is counted once per selection metric (experiments
    that select by the same metric from the same search runs choose the same rates).
    """
    scale = exp_mod.get_scale(scale_name)
    experiments = {n: exp_mod.load_experiment(n) for n in exp_mod.paper_experiments()}
    programs = []
    for task in dict.fromkeys(t for e in experiments.values() for t in e.tasks_at(scale_name)):
        members = [e for e in experiments.values() if task in e.tasks_at(scale_name)]
        for stage in STAGES:
            plans = {}
            for e in members:
                lr = {(c.label, f): scale.lr_grid[0] for c in e.configs for f in e.flips}  # one stand-in choice
                plans[e.name] = plan_stage(e, scale, task, stage, None if stage == "search" else lr)
            for group in merge.by_shapes(plans).values():
                by_selection: dict[str, dict] = {}
                for name, plan in group.items():
                    key = "" if stage == "search" else experiments[name].selection
                    by_selection.setdefault(key, {})[name] = plan
                parts = [merge.merge_plans(g)[0] for g in by_selection.values()]
                runs = sum(len(part.runs) for part in parts)
                static, flipped = parts[0].static, any(merge.flips(part.hparams) for part in parts)
                programs.append({"program": merge.program_name(task, stage, static, flipped), "task": task,
                                 "stage": stage, "runs": runs, "n_max": static.n_max,
                                 "experiments": sorted(group)})  # fmt: skip
    return programs


# ------------------------------------------------------------------ report


def _pool_note(start_pool: Any) -> str:
    if start_pool == 0:
        return (" Our env without a start pool (`--start-pool 0`: a packed reset on every step where an episode "
                "ended).")
    size = f"the default start pool ({envs.DEFAULT_START_POOL} on the MuJoCo tasks, none on the probe)" \
        if start_pool is None else f"a start pool of {start_pool} (`--start-pool`)"
    return (f" Our env with {size}: each env's next episode starts drawn ahead, every env's at once when one "
            "runs out; the same values.")


def _clip_note(clip_actions: Any) -> str:
    if clip_actions:
        return " Our env clips each action to the task's action range before its step (the default)."
    return " Our env passes the raw sampled action to the task (`--no-clip-actions`)."


def _solver_note(mjx_solver: Any) -> str:
    if mjx_solver is None:
        return ""
    iterations, ls_iterations = mjx_solver
    return (f" Opt-in physics: MJX solver {iterations} iterations, {ls_iterations} line-search steps in our"
            " programs and the raw limit; Brax's own trainer (f) keeps its task defaults.")


def _impl_note(impl: Any) -> str:
    if impl != "warp":
        return ""
    return (" MuJoCo Warp (`--mjx-impl warp`, opt-in) in our programs and the raw limit, its contact buffer sized for"
            " the largest R; Brax's own trainer (f) keeps MJX's JAX implementation.")


def _linesearch_note(chunk: Any, impl: Any = "jax") -> str:
    if impl == "warp":
        return ""
    if chunk == 0:
        return " MJX's own line-search loop (`--mjx-linesearch-chunk 0`) in our programs and the raw limit."
    chunk = linesearch.DEFAULT_CHUNK if chunk is None else chunk
    return (f" MJX's line search in unrolled chunks of {chunk} that stop when the whole batch is done (same values)"
            f" in our programs and the raw limit, where its cap is above {chunk} (a cap of at most {chunk}, ant's and"
            " humanoid's 4, keeps MJX's loop, so those tasks have no (a0)); Brax's own trainer (f) keeps MJX's loop.")


def _epochs_note(epochs: list[float] | None) -> str:
    if not epochs:
        return ""
    return (f" (Brax's own steps/s by training epoch: {', '.join(f'{x:,.0f}' for x in epochs)}; the first compiles,"
            " the median of the others is the rate)")


def render_markdown(report: dict[str, Any]) -> str:
    dev = report["device"]
    v = report["versions"]
    lines = [
        f"Device: {dev['device_kind']} ({dev['platform']}), {report['date']}; jax {v.get('jax')}, "
        f"brax {v.get('brax')}, mujoco {v.get('mujoco')}, mujoco-mjx {v.get('mujoco-mjx')}; "
        f"T = {report['preset']['steps']} steps per stepping program, median of {report['preset']['reps']}."
        + _solver_note(report["preset"].get("mjx_solver"))
        + _linesearch_note(report["preset"].get("mjx_linesearch_chunk"), report["preset"].get("mjx_impl"))
        + _impl_note(report["preset"].get("mjx_impl"))
        + _pool_note(report["preset"].get("start_pool"))
        + _clip_note(report["preset"].get("clip_actions", False)),
        "",
        "| task | R | (a) raw MJX ms/step | raw steps/s | our env ms/step | (c) rollout ms/step | (c) learn ms/iter "
        "| (b) trainer steps/s | (b)/(a) | (a0) MJX's own line search ms/step | (b)/(a0) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        a0 = (f"{r['mjx_loop_ms_per_step']:.2f} | {r['trainer_over_mjx_loop']:.2f}" if "mjx_loop_ms_per_step" in r
              else "— | —")  # fmt: skip
        lines.append(
            f"| {r['task']} | {r['runs']} | {r['raw_ms_per_step']:.2f} | {r['raw_steps_per_s']:,.0f} | "
            f"{r['env_ms_per_step']:.2f} | {r['rollout_ms_per_step']:.2f} | {r['learn_ms']:.1f} | "
            f"{r['trainer_steps_per_s']:,.0f} | {r['trainer_over_raw']:.2f} | {a0} |"
        )
    for r in report["rows"]:
        if "env_episodes_ended" in r or "transition_ms_per_step" in r:
            parts = [f"{r.get('env_episodes_ended', '?')} of {r['runs']} envs ended an episode in the env program"]
            if "transition_ms_per_step" in r:
                parts.append(f"our env step without its auto-reset (`Env.transition`) {r['transition_ms_per_step']:.2f}"
                             f" ms/step (raw {r['raw_ms_per_step']:.2f}, with the reset {r['env_ms_per_step']:.2f})")
            if "refill_ms" in r:
                came = {True: "came", False: "did not come"}.get(r.get("env_pool_refilled"), "?")
                parts.append(f"one refill of every env's start pool {r['refill_ms']:.2f} ms (one {came} inside the "
                             "env program)")
            lines.append(f"\n{r['task']} R = {r['runs']}: " + "; ".join(parts) + ".")
    for skipped in report.get("not_timed", []):
        lines.append(f"\nNot timed (deadline): {skipped['task']} R = {skipped['runs']}: {', '.join(skipped['programs'])}")
    if report["compile"]:
        lines += ["", "| full iteration program | R | (d) trace s | (d) compile s | (e) program memory GiB |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for c in report["compile"]:
            mem = f"{c['program_gib']:.2f}" if "program_gib" in c else "n/a"
            trace = f"{c['trace_s']:.1f}" if "trace_s" in c else "n/a"
            lines.append(f"| {c['task']} | {c['runs']} | {trace} | {c['compile_s']:.1f} | {mem} |")
        if all(c.get("concurrent_compiles") == 1 for c in report["compile"]):
            lines.append("\n(d): traced, then compiled by itself after the other programs, as a sweep compiles it.")
    for b in report["brax"]:
        if "skipped" in b:
            lines.append(f"\n(f) {b['task']}: skipped ({b['skipped']})")
            continue
        brax_sps = b["brax"].get("steps_per_s", float("nan"))
        lines.append(
            f"\n(f) {b['task']} at Brax's configuration ({b['num_envs']} envs, unroll {b['unroll_length']}, "
            f"{b['num_minibatches']} minibatches, {b['updates_per_batch']} updates per batch): ours "
            f"{b['ours']['steps_per_s']:,.0f} steps/s, Brax {brax_sps:,.0f} steps/s"
            + (f", ours/Brax {b['ours_over_brax']:.2f}" if "ours_over_brax" in b else f" ({b['brax'].get('error')})")
            + _epochs_note(b["brax"].get("epoch_steps_per_s"))
        )
    p = report.get("projection")
    if p:
        lines += ["", f"Projection ({p['scale']} scale, {p['iterations']} iterations per run, each program alone "
                      f"on one device; measured: {', '.join(p['measured_tasks'])}):", "",
                  "| figure | GPU-hours |", "|---|---|"]  # fmt: skip
        lines += [f"| {f['experiment']} | {f['gpu_hours']:,.1f} |" for f in p["figures"]]
        lines.append(f"| **total** | **{p['total_gpu_hours']:,.1f}** |")
        lines.append(f"\nLongest single program: {p['longest_program_hours']:,.1f} h.")
        m = p["merged"]
        lines.append(f"\n`discount-jax sweep all` (each task's plans of equal shapes in one program, each shared run "
                     f"once): {len(m['programs'])} programs, **{m['total_gpu_hours']:,.1f}** GPU-hours, the longest "
                     f"{m['longest_program_hours']:,.1f} h.")
    return "\n".join(lines) + "\n"


def preset_from_args(args) -> Preset:
    """The preset the command line's arguments (`build_parser`) name, with their changes."""
    name = args.preset if args.preset != "auto" else ("gpu" if jax.default_backend() == "gpu" else "cpu")
    if name not in PRESETS:
        raise ValueError(f"--preset: unknown preset {name!r}; allowed: auto, {', '.join(PRESETS)}")
    preset = PRESETS[name]
    changes: dict[str, Any] = {}
    if args.tasks:
        changes["tasks"] = tuple(t.strip() for t in args.tasks.split(","))
        for task in changes["tasks"]:
            if task not in envs.TASKS:
                raise ValueError(f"unknown task {task!r}; allowed: {', '.join(envs.TASKS)}")
    if args.runs:
        changes["runs"] = tuple(int(r) for r in args.runs.split(","))
        if any(r < 1 for r in changes["runs"]):
            raise ValueError(f"run counts must be >= 1, got {args.runs!r}")
    if args.steps is not None:
        if args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        changes["steps"] = args.steps
    if args.no_brax:
        changes["brax"] = None
    if getattr(args, "brax_tasks", None):
        changes["brax_tasks"] = tuple(t.strip() for t in args.brax_tasks.split(","))
        for task in changes["brax_tasks"]:
            if task not in envs.MUJOCO_TASKS:
                raise ValueError(f"--brax-tasks: {task!r} is not a MuJoCo task; allowed: {', '.join(envs.MUJOCO_TASKS)}")
    if args.no_full_program:
        changes["full_program"] = False
    if args.transition:
        changes["transition"] = True
    changes["env"] = cli.env_config_from_args(args, preset.env, tasks=changes.get("tasks", preset.tasks))
    return dataclasses.replace(preset, **changes)


def run_from_args(args) -> int:
    """The benchmark on its parsed arguments: the report in `args.out` (bench.json, bench.md)."""
    preset = preset_from_args(args)
    out = results.prepare_out_dir(args.out, force=args.force)

    def write(report: dict) -> None:
        results.atomic_write_json(out / "bench.json", report)
        results.atomic_write_bytes(out / "bench.md", render_markdown(report).encode())

    hlo_dir = None
    if args.dump_hlo:
        hlo_dir = out / "hlo"
        hlo_dir.mkdir(exist_ok=True)
    report = run_bench(preset, deadline_s=args.deadline, log=lambda m: print(m, flush=True), on_update=write,
                       hlo_dir=hlo_dir)  # fmt: skip
    write(report)
    print(render_markdown(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's options; the env options are the ones `train` and `sweep` take."""
    p = argparse.ArgumentParser(prog="benchmarks/bench.py", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--preset", default="auto", help=f"a preset ({', '.join(PRESETS)}), or auto (the default): gpu "
                                                    "on a GPU, else cpu")  # fmt: skip
    p.add_argument("--tasks", default=None, help="comma-separated tasks (default: the preset's)")
    p.add_argument("--runs", default=None, help="comma-separated run counts R (default: the preset's)")
    p.add_argument("--steps", type=int, default=None, help="scan length T of the stepping programs")
    p.add_argument("--no-brax", action="store_true")
    p.add_argument("--brax-tasks", default=None,
                   help="comma-separated MuJoCo tasks of (f), ours against Brax's PPO (default: halfcheetah)")  # fmt: skip
    p.add_argument("--no-full-program", action="store_true", help="skip (d, e): the full program's compile")
    p.add_argument("--transition", action="store_true",
                   help="also time (a''), our env step without its auto-reset (Env.transition)")  # fmt: skip
    p.add_argument("--deadline", type=float, default=1e9, help="stop timing after this many seconds")
    p.add_argument("--force", action="store_true")
    p.add_argument("--dump-hlo", action="store_true", help="write the stepping programs' optimised HLO to OUT/hlo")
    cli.add_env_flags(p, backend=True)
    return p


def main(argv: list[str] | None = None) -> int:
    """Runs the benchmark; bad input and file-system errors end in one line (`bench: error: ...`), exit 2."""
    args = build_parser().parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, OSError) as error:
        print(f"bench: error: {cli.error_line(error)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
