"""The sweep runner: per task, the whole grid x seeds as one compiled program, sharded over devices.

A sweep of an experiment at a scale runs, per task:

1. the learning-rate search: every configuration x learning-rate pair x
   search seeds, one program; the winner per configuration maximises the mean
   over seeds of the last 100 training episodes (undiscounted in scenario 1,
   discounted in scenario 2; a diverged run counts as -inf);
2. the final stage: every configuration at its chosen learning rates x the
   final seeds (disjoint from the search's), one program.

Each program is driven from Python in chunks of iterations (a progress bar,
and an orbax checkpoint every few chunks); `resume=True` continues a killed
sweep from its last checkpoint and gives the same results as an uninterrupted
run.  The run axis is sharded over all devices (`jax.sharding`), padded to a
multiple of the device count with copies of run 0 that are dropped.

`run_sweeps` (`discount-jax sweep A,B,...` or `sweep all`) runs several
experiments in shared programs: per task and stage, the plans of equal shapes
are one program and a run two experiments share runs once (`merge`); each
experiment's outputs are written as `run_sweep` writes them, in `OUT/NAME/`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from discount_jax import cli
from discount_jax import config as cfg
from discount_jax import envs, experiment as exp_mod, interrupts, merge, results
from discount_jax.train import chunk_length, make_trainer

STAGES = ("search", "final")


class SweepInterrupted(RuntimeError):
    """Raised by the `stop_after_chunks` hook (tests use it to simulate a kill)."""


class CheckpointError(RuntimeError):
    """A stage's latest checkpoint cannot be read: which stage, which path, and what to delete to go on."""


def say(message: str) -> None:
    """One status line of a sweep (what compiles, what a resume reuses), flushed at once."""
    print(message, flush=True)


@dataclasses.dataclass
class StagePlan:
    """The runs of one (task, stage) program: one row per run, and their stacked inputs."""

    task: str
    stage: str
    static: cfg.StaticConfig
    runs: pd.DataFrame  # run, config, flip, seed, lr_actor, critic_lr_ratio
    hparams: cfg.HParams  # stacked [R]


def static_for(experiment: exp_mod.Experiment, scale: exp_mod.Scale, task: str) -> cfg.StaticConfig:
    """Shapes of a task's program: `h_max`/`n_max` from its largest horizon and extra count."""
    h_max = n_max = 0
    for config in experiment.configs:
        options = dict(config.options)
        if config.algorithm == "ppo_fhtd":
            h_max = max(h_max, 1024 if options.get("fhtd_param", 1) == 2 else options.get("horizon", 1))
        if config.algorithm == "ppo_td_ex":
            n_max = max(n_max, options.get("n_extra", 0))
    return cfg.StaticConfig(task=task, h_max=h_max, n_max=n_max, flip=True in experiment.flips, **scale.static_options())


def plan_stage(
    experiment: exp_mod.Experiment, scale: exp_mod.Scale, task: str, stage: str, chosen: dict | None = None
) -> StagePlan:
    """Search: configs x flips x lr grid x search seeds.  Final: configs x flips at `chosen` lr x final seeds."""
    rows, grid = [], []
    for config in experiment.configs:
        for flip in experiment.flips:
            if stage == "search":
                combos = [(lr, beta, s) for lr, beta in scale.lr_grid for s in range(scale.search_seeds)]
            else:
                lr, beta = chosen[(config.label, flip)]
                combos = [(lr, beta, exp_mod.FINAL_SEED_OFFSET + s) for s in range(scale.seeds)]
            for lr, beta, seed in combos:
                rows.append(dict(config=config.label, flip=flip, seed=seed, lr_actor=lr, critic_lr_ratio=beta))
                grid.append(config.hparams(flip=flip, lr_actor=lr, critic_lr_ratio=beta))
    static = static_for(experiment, scale, task)
    hp = cfg.stack_hparams(grid)
    cfg.check_hparams(hp, static)
    runs = pd.DataFrame(rows)
    runs.insert(0, "run", np.arange(len(runs)))
    return StagePlan(task, stage, static, runs, hp)


def _mesh() -> Mesh:
    return Mesh(np.asarray(jax.devices()), ("runs",))


def _shard(tree, mesh: Mesh):
    """Host arrays with a leading run axis -> global arrays sharded over the run axis."""
    sharding = NamedSharding(mesh, PartitionSpec("runs"))

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _fetch(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def _pad_runs(tree, n_devices: int):
    """Pads the run axis to a multiple of the device count with copies of run 0."""
    n = len(np.asarray(jax.tree.leaves(tree)[0]))
    extra = (-n) % n_devices
    if not extra:
        return tree
    return jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[:1], extra, 0)]), tree)


class _Checkpoints:
    """Orbax checkpoints of a stage: the train state, the metrics so far and the chunk counter.

    The two latest finalised checkpoints are kept, so that a latest one that cannot be read costs one
    checkpoint interval, not the stage.
    """

    KEEP = 2

    def __init__(self, directory: Path):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.directory = directory
        options = ocp.CheckpointManagerOptions(max_to_keep=self.KEEP)
        self.manager = ocp.CheckpointManager(directory.resolve(), options=options)

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def steps(self) -> list[int]:
        return sorted(int(s) for s in self.manager.all_steps())

    @staticmethod
    def _split(payload: dict) -> tuple[dict, list, Any]:
        """Orbax refuses zero-size arrays (MJX states hold some, e.g. `act` of tasks without
        actuator state): save the non-empty leaves by index, rebuild the rest from the template."""
        leaves, treedef = jax.tree.flatten(payload)
        return {str(i): x for i, x in enumerate(leaves) if np.size(x)}, leaves, treedef

    def save(self, chunk: int, payload: dict) -> None:
        saved, _, _ = self._split(payload)
        with interrupts.deferred():  # a stop waits for the checkpoint to be finalised
            self.manager.save(chunk, args=self._ocp.args.StandardSave(saved))
            self.manager.wait_until_finished()

    def restore(self, chunk: int, template: dict) -> dict:
        saved, leaves, treedef = self._split(template)
        abstract = jax.tree.map(self._ocp.utils.to_shape_dtype_struct, saved)
        restored = self.manager.restore(chunk, args=self._ocp.args.StandardRestore(abstract))
        return jax.tree.unflatten(treedef, [restored.get(str(i), x) for i, x in enumerate(leaves)])

    def read_all(self, chunk: int) -> None:
        """Reads every array of checkpoint `chunk` (no template needed): raises what orbax raises if one is bad."""
        self.manager.restore(chunk, args=self._ocp.args.StandardRestore())

    def close(self) -> None:
        self.manager.close()


UNFINALISED = "*.orbax-checkpoint-tmp*"  # orbax's name for a checkpoint whose write did not finish


def check_checkpoints(out: Path) -> None:
    """Before anything compiles on `--resume`: every unfinished stage's latest checkpoint is read whole.

    A checkpoint whose write was cut short (never finalised) is removed, and said so: its stage resumes from
    the checkpoint before it. One that cannot be read raises `CheckpointError`, naming the stage, the path and
    what to delete; nothing in `out` is changed then.
    """
    root = out / "checkpoints"
    if not root.is_dir():
        return
    for directory in sorted(p for p in root.iterdir() if p.is_dir()):
        name = directory.name
        if (out / "stages" / f"{name}.csv").is_file():
            continue  # finished: its table supersedes the checkpoint
        discard_unfinalised(directory)
        checkpoints = _Checkpoints(directory)
        try:
            steps = checkpoints.steps()
            if not steps:
                continue
            try:
                checkpoints.read_all(steps[-1])
            except Exception as error:  # noqa: BLE001 - orbax and TensorStore raise many kinds
                path = directory / str(steps[-1])
                then = (f"it then resumes from its checkpoint after chunk {steps[-2]}" if len(steps) > 1
                        else "it then starts again from its first chunk")  # fmt: skip
                cause = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
                raise CheckpointError(
                    f"stage {name}: its checkpoint after chunk {steps[-1]} ({path}) cannot be read ({cause}); "
                    f"delete that directory and resume again: {then}"
                ) from error
        finally:
            checkpoints.close()


def describe_progress(out: Path) -> str:
    """What a sweep in `out` has safely on disk: its finished stages and each unfinished one's latest checkpoint."""
    out = Path(out)
    finished = sorted(p.stem for p in (out / "stages").glob("*.csv")) if (out / "stages").is_dir() else []
    saved = []
    if (out / "checkpoints").is_dir():
        for directory in sorted(p for p in (out / "checkpoints").iterdir() if p.is_dir()):
            steps = sorted(int(p.name) for p in directory.iterdir() if p.is_dir() and p.name.isdigit())
            if steps and directory.name not in finished:
                saved.append(f"{directory.name} up to chunk {steps[-1]}")
    parts = []
    if finished:
        parts.append(f"finished stages: {', '.join(finished)}")
    if saved:
        parts.append(f"checkpoints: {', '.join(saved)}")
    return f"safe in {out}: {'; '.join(parts)}" if parts else f"nothing finished or checkpointed yet in {out}"


def discard_unfinalised(directory: Path) -> None:
    """Removes the checkpoints of `directory` whose write never finished, with one line for each."""
    if not directory.is_dir():
        return
    for tmp in sorted(directory.glob(UNFINALISED)):
        say(f"{directory.name}: discarding an unfinalised checkpoint ({tmp.name}: its write was cut short)")
        shutil.rmtree(tmp, ignore_errors=True)


def run_stage(
    plan: StagePlan,
    scale: exp_mod.Scale,
    checkpoint_dir: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_after_chunks: int | None = None,
    name: str | None = None,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Runs one stage's program in chunks; returns its tidy table and timings.

    SIGINT and SIGTERM (`interrupts`) stop it between chunks or inside one, never inside a checkpoint's
    write; the `Interrupted` it raises says which chunk was running.
    """
    static = plan.static
    name = name or f"{plan.task}-{plan.stage}"
    chunk = chunk_length(static.num_iterations, scale.chunk_iterations)
    n_chunks = static.num_iterations // chunk
    n_runs = len(plan.runs)
    mesh = _mesh()
    keys = np.stack([np.asarray(jax.random.PRNGKey(int(s))) for s in plan.runs.seed])
    hp = _shard(_pad_runs(plan.hparams, mesh.size), mesh)
    keys = _shard(_pad_runs(keys, mesh.size), mesh)
    try:
        init, step, compiled, compile_s = _program(static, chunk, hp, keys, name=name, n_runs=n_runs)
    except interrupts.Interrupted as stop:
        raise stop.at(f"compiling {name}")
    state = init(hp, keys)

    padded = len(np.asarray(plan.hparams.algorithm)) + (-n_runs) % mesh.size
    shapes = jax.eval_shape(step, state, hp)[1]
    buffer = {k: np.full((padded, static.num_iterations), np.nan, np.float64) for k in shapes}
    checkpoints = _Checkpoints(checkpoint_dir)
    first = 0
    if resume and checkpoints.latest() is not None:
        first = int(checkpoints.latest())
        restored = checkpoints.restore(first, {"state": state, "metrics": buffer})
        state, buffer = restored["state"], {k: np.asarray(v) for k, v in restored["metrics"].items()}
        say(f"{name}: resuming at chunk {first + 1} of {n_chunks} (its checkpoint after chunk {first})")

    bar = _progress_bar(static.num_iterations, f"{name} ({n_runs} runs)", progress, first * chunk)
    start = time.perf_counter()
    c = first
    try:
        for c in range(first, n_chunks):
            state, metrics = compiled(state, hp)
            metrics = _fetch(interrupts.wait_ready(metrics))
            for k, v in metrics.items():
                buffer[k][:, c * chunk : (c + 1) * chunk] = np.asarray(v)
            _update_bar(bar, chunk, buffer["episode_return"][:n_runs, (c + 1) * chunk - 1])
            done = c + 1
            if done < n_chunks and done % scale.checkpoint_every == 0:
                checkpoints.save(done, {"state": state, "metrics": buffer})
            if stop_after_chunks is not None and done >= stop_after_chunks and done < n_chunks:
                raise SweepInterrupted(f"stopped after chunk {done} of {n_chunks}")
    except interrupts.Interrupted as stop:
        raise stop.at(f"{name}, chunk {c + 1} of {n_chunks}")
    finally:
        bar.close()
        checkpoints.close()
    run_s = time.perf_counter() - start
    final_state = _fetch(state)
    table = stage_table(plan, {k: v[:n_runs] for k, v in buffer.items()}, np.asarray(final_state.diverged_at)[:n_runs])
    timing = dict(compile_s=compile_s, run_s=run_s, runs=n_runs, devices=mesh.size, chunk_iterations=chunk)
    return table, timing


_PROGRAMS: dict = {}


def _program(static: cfg.StaticConfig, chunk: int, hp, keys, *, name: str = "stage", n_runs: int | None = None):
    """The jitted init and the compiled chunk program, cached per (static config, chunk, run count, devices).

    Stages with the same shapes (a search and a final stage of equal run
    counts, or a resumed stage) share one compilation.  Returns the compile
    time of this call (0 when cached).  The compile runs in a worker thread
    (`interrupts.in_thread`), so that a signal stops the sweep during it, and
    is announced with its size and then its time.
    """
    n_padded = int(keys.shape[0])
    static = program_static(static, n_padded, len(jax.devices()))
    cache_key = (static, chunk, n_padded, len(jax.devices()))
    size = f"{n_runs or n_padded} runs x {static.num_iterations} iterations (chunks of {chunk}), {static.task}"
    if cache_key in _PROGRAMS:
        init, step, compiled = _PROGRAMS[cache_key]
        say(f"{name}: {size}, on the program compiled for an earlier stage of the same shapes")
        return init, step, compiled, 0.0
    trainer = make_trainer(static)
    # Every leaf of the inputs, state and metrics has the run axis first: shard it, so the
    # state a chunk returns has exactly the shardings the next chunk was compiled for.
    runs = NamedSharding(_mesh(), PartitionSpec("runs"))
    init = jax.jit(jax.vmap(trainer.init), in_shardings=(runs, runs), out_shardings=runs)
    donate = (0,) if jax.default_backend() != "cpu" else ()
    step = jax.jit(
        jax.vmap(lambda s, h: trainer.run_iterations(s, h, chunk)),
        in_shardings=(runs, runs), out_shardings=runs, donate_argnums=donate,
    )  # fmt: skip
    start = time.perf_counter()
    say(f"compiling {name}: {size}, on {len(jax.devices())} {jax.default_backend()} device(s)...")
    compiled = interrupts.in_thread(lambda: step.lower(init(hp, keys), hp).compile())  # traced there too
    compile_s = time.perf_counter() - start
    say(f"compiled {name} in {compile_s:.1f} s")
    _PROGRAMS[cache_key] = (init, step, compiled)
    return init, step, compiled, compile_s


def program_static(static: cfg.StaticConfig, runs: int, devices: int) -> cfg.StaticConfig:
    """The program's static config for `runs` (padded) runs on `devices` devices: on warp, sized for them.

    Warp's contact buffer is one array that every world of the program shares, so its runs cannot be
    sharded over devices (each device would need a buffer of its own): warp sweeps run on one device.
    """
    if static.mjx_impl != "warp":
        return static
    check_warp_devices(devices)
    return dataclasses.replace(static, warp_runs=runs)


def check_warp_devices(devices: int) -> None:
    """A warp sweep's programs need one device (see `program_static`)."""
    if devices > 1:
        raise ValueError(f"mjx_impl='warp' sweeps run on one device (its contact buffer is shared by all the "
                         f"program's worlds, so its runs cannot be sharded); this process sees {devices}")  # fmt: skip


def _progress_bar(total: int, desc: str, enabled: bool, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="it", initial=initial, disable=not enabled, dynamic_ncols=True)


def _update_bar(bar, n: int, returns: np.ndarray) -> None:
    finite = returns[np.isfinite(returns)]
    if finite.size:
        bar.set_postfix(mean_return=f"{finite.mean():.1f}", refresh=False)
    bar.update(n)


def stage_table(plan: StagePlan, metrics: dict[str, np.ndarray], diverged_at: np.ndarray) -> pd.DataFrame:
    """One row per (run, iteration): the run's configuration, seed, stage, hyper-parameters and metrics."""
    n_runs, n_iter = next(iter(metrics.values())).shape
    runs = plan.runs.copy()
    params = pd.DataFrame(cfg.hparams_table(plan.hparams)).drop(columns=["lr_actor", "critic_lr_ratio"])
    runs = pd.concat([runs.reset_index(drop=True), params], axis=1)
    runs["diverged_at"] = np.where(diverged_at >= 0, diverged_at + 1, -1)  # 1-based iteration, -1: never
    runs.insert(0, "stage", plan.stage)
    runs.insert(0, "task", plan.task)
    table = runs.loc[np.repeat(np.arange(n_runs), n_iter)].reset_index(drop=True)
    table.insert(5, "iteration", np.tile(np.arange(1, n_iter + 1), n_runs))
    for key, value in metrics.items():
        table[key] = value.reshape(-1)
    table["diverged"] = table["diverged"].astype(bool)
    table["env_steps"] = table["env_steps"].astype(np.int64)
    table["episodes_completed"] = table["episodes_completed"].astype(np.int64)
    return table


def choose_learning_rates(search: pd.DataFrame, selection: str) -> pd.DataFrame:
    """Per (config, flip): the (lr_actor, beta) maximising the mean over seeds of the final `selection` value."""
    last = search[search.iteration == search.iteration.max()].copy()
    last["score"] = np.where(last.diverged | ~np.isfinite(last[selection]), -np.inf, last[selection])
    scores = last.groupby(["config", "flip", "lr_actor", "critic_lr_ratio"], sort=False)["score"].mean()
    scores = scores.reset_index()
    best = scores.loc[scores.groupby(["config", "flip"], sort=False)["score"].idxmax()]
    return best.rename(columns={"score": f"search_{selection}"}).reset_index(drop=True)


def run_sweep(
    experiment: exp_mod.Experiment,
    scale_name: str,
    out: Path,
    *,
    scale: exp_mod.Scale | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    stop_after: tuple[str, int] | None = None,
    plot: bool = True,
) -> pd.DataFrame:
    """Runs every task's search and final stage; writes `results.csv`, `chosen_lr.csv`, `config.json`.

    `stop_after=("TASK-STAGE", n)` raises `SweepInterrupted` after chunk `n` of
    that stage (after its checkpoint): a kill, for tests of `resume`.
    """
    scale = scale or exp_mod.get_scale(scale_name)
    out = Path(out)
    identity = _identity([experiment], scale_name, scale)
    _prepare(out, identity, resume=resume, force=force)
    started = time.perf_counter()
    with interrupts.polled():  # SIGINT and SIGTERM are raised at the runner's polls (`interrupts`)
        done = _run_programs([experiment], scale_name, scale, out, resume, progress, stop_after, merged=False)
        return _write_experiment(out, experiment, identity, done[experiment.name], started, plot)


def run_sweeps(
    experiments: Sequence[exp_mod.Experiment],
    scale_name: str,
    out: Path,
    *,
    scale: exp_mod.Scale | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    stop_after: tuple[str, int] | None = None,
    plot: bool = True,
) -> dict[str, pd.DataFrame]:
    """Several experiments' sweeps in shared programs (`merge`); each one's outputs in `out/NAME/`.

    Per task and stage, the experiments' plans of equal shapes run as one program
    (`TASK-STAGE-hH-nN[-flip]`, the name `stop_after` takes), each shared run once;
    each experiment still chooses its own learning rates from its own search runs.
    """
    names = [e.name for e in experiments]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"run_sweeps needs distinct experiments, got {names}")
    scale = scale or exp_mod.get_scale(scale_name)
    out = Path(out)
    identity = _identity(experiments, scale_name, scale)
    _prepare(out, identity, resume=resume, force=force)
    started = time.perf_counter()
    tables = {}
    with interrupts.polled():  # SIGINT and SIGTERM are raised at the runner's polls (`interrupts`)
        done = _run_programs(experiments, scale_name, scale, out, resume, progress, stop_after, merged=True)
        for e in experiments:
            merged_with = [n for n in names if n != e.name]
            tables[e.name] = _write_experiment(out / e.name, e, {**identity, "experiment": e.name,
                                               "merged_with": merged_with}, done[e.name], started, plot)  # fmt: skip
    return tables


def _identity(experiments, scale_name: str, scale: exp_mod.Scale) -> dict:
    names = ",".join(e.name for e in experiments)
    values = dataclasses.asdict(scale)
    # The start pool as it resolves for the sweep's tasks, so that the default and `--start-pool 8` are one sweep.
    tasks = {t for e in experiments for t in e.tasks_at(scale_name)}
    pools = {envs.resolve_start_pool(t, scale.start_pool) for t in tasks}
    if len(pools) == 1:
        values["start_pool"] = pools.pop()
    # How start states are drawn changes every value: a sweep begun otherwise cannot resume (its checkpoints differ too).
    return {"experiment": names, "scale": scale_name, "scale_values": values, "env_starts": envs.START_SCHEME,
            "tasks": sorted(tasks)}


@dataclasses.dataclass
class _Done:
    """One experiment's share of a sweep's programs."""

    tables: list = dataclasses.field(default_factory=list)  # its search and final tables, per task
    chosen: list = dataclasses.field(default_factory=list)  # its chosen learning rates, per task
    stages: dict = dataclasses.field(default_factory=dict)  # program name -> timing, of the programs it ran in


def _run_programs(experiments, scale_name, scale, out, resume, progress, stop_after, *, merged) -> dict[str, _Done]:
    """Per task: every search program, the learning-rate choice, every final program."""
    done = {e.name: _Done() for e in experiments}
    tasks = list(dict.fromkeys(t for e in experiments for t in e.tasks_at(scale_name)))
    for task in tasks:
        members = [e for e in experiments if task in e.tasks_at(scale_name)]
        chosen: dict[str, dict | None] = {e.name: None for e in members}
        for stage in STAGES:
            plans = {e.name: plan_stage(e, scale, task, stage, chosen[e.name]) for e in members}
            for group in merge.by_shapes(plans).values():
                program, where = merge.merge_plans(group)
                name = merge.program_name(task, stage, program.static) if merged else f"{task}-{stage}"
                table, timing = _stage(program, name, scale, out, resume, progress, stop_after)
                for e_name, plan in group.items():
                    done[e_name].tables.append(merge.split_table(table, plan.runs, where[e_name]))
                    done[e_name].stages[name] = timing
            if stage == "search":
                for e in members:
                    search = done[e.name].tables[-1]
                    best = choose_learning_rates(search, e.selection)
                    best.insert(0, "task", task)
                    done[e.name].chosen.append(best)
                    chosen[e.name] = {
                        (r.config, bool(r.flip)): (r.lr_actor, r.critic_lr_ratio) for r in best.itertuples()
                    }
    return done


def _write_experiment(out: Path, experiment, identity: dict, done: _Done, started: float, plot: bool) -> pd.DataFrame:
    """An experiment's `results.csv`, `chosen_lr.csv`, `config.json` (and plots) in `out`."""
    table = pd.concat(done.tables, ignore_index=True)
    table.insert(0, "experiment", experiment.name)
    with interrupts.deferred():
        if jax.process_index() == 0:
            _write_outputs(out, experiment, identity, done, table, started)
    if plot and jax.process_index() == 0:
        from discount_jax import plots

        plots.plot_dir(out, force=True)
    return table


def _write_outputs(out: Path, experiment, identity: dict, done: _Done, table: pd.DataFrame, started: float) -> None:
    """`results.csv`, `chosen_lr.csv` and `config.json`, each written atomically."""
    results.atomic_write_table(out / "results.csv", table)
    results.atomic_write_table(out / "chosen_lr.csv", pd.concat(done.chosen, ignore_index=True))
    results.atomic_write_json(out / "config.json", {
        **identity, "title": experiment.title, "metric": experiment.metric, "selection": experiment.selection,
        "tasks": list(dict.fromkeys(table.task)), "configs": [dataclasses.asdict(c) for c in experiment.configs],
        "flips": list(experiment.flips), "versions": results.package_versions(),
        "device": results.device_description(), "stages": done.stages,
        "wall_time_s": time.perf_counter() - started,
    })  # fmt: skip


def _prepare(out: Path, identity: dict, *, resume: bool, force: bool) -> None:
    if resume and force:
        raise ValueError("choose one of resume (continue the sweep in the directory) and force (start it anew)")
    marker = out / "sweep.json"
    if resume and not marker.is_file():  # a typo in --out must not restart a long sweep from zero
        what = "does not exist" if not out.exists() else "holds no sweep (no sweep.json)"
        raise ValueError(f"--resume: {out} {what}, so there is nothing to resume; run without --resume to start "
                         "a sweep there")  # fmt: skip
    results.prepare_out_dir(out, force=force, resume=resume, resumable=True)
    if resume:
        previous = json.loads(marker.read_text())
        differences = _differences(previous, json.loads(json.dumps(identity)))
        if differences:
            why = ""
            if "clip_actions" in differences:
                was = previous.get("scale_values", {}).get("clip_actions", ABSENT_MEANS["clip_actions"])
                why = (f"; its runs {'clipped' if was else 'did not clip'} actions to the action range, so its "
                       f"runs are different runs: resume {'without' if was else 'with'} --no-clip-actions, or "
                       "start anew in another directory")  # fmt: skip
            raise ValueError(f"{out} holds a different sweep ({previous['experiment']} at {previous['scale']}; "
                             f"differs in {', '.join(differences)}); resume needs the same experiment, scale "
                             f"and options{why}")  # fmt: skip
    if resume:
        check_checkpoints(out)
    if force:
        for name in ("checkpoints", "stages", "plots"):
            shutil.rmtree(out / name, ignore_errors=True)
    if jax.process_index() == 0:
        results.atomic_write_json(marker, identity)


SAME_VALUES = {"mjx_linesearch_chunk"}  # scale options a resumed sweep may change: same values (linesearch.py)
# Scale options whose default changed after they were added: absent from a marker means the old default.
# (`start_pool` was 0 before it had a default of None, a pool of 8 on the MuJoCo tasks; actions were
# unclipped before `clip_actions` existed.)
ABSENT_MEANS = {"start_pool": 0, "clip_actions": False}


def _differences(previous: dict, now: dict) -> list[str]:
    """Names of what differs between two sweep identities.

    A scale option added after a sweep began is absent from its marker: absent counts as the
    option's default (e.g. `mjx_solver=None`), so such a sweep still resumes, or the default it had then
    (`ABSENT_MEANS`).  Options that change how values are computed but not the values (`SAME_VALUES`)
    may differ.
    """
    names = [k for k in ("experiment", "scale", "env_starts") if previous.get(k) != now.get(k)]
    if "tasks" in previous and previous["tasks"] != now.get("tasks"):  # recorded since `--tasks` exists
        names.append("tasks")
    defaults = {f.name: f.default for f in dataclasses.fields(exp_mod.Scale) if f.default is not dataclasses.MISSING}
    defaults.update(ABSENT_MEANS)
    old, new = previous.get("scale_values", {}), now["scale_values"]
    for key in sorted((set(old) | set(new)) - SAME_VALUES):
        if old.get(key, json.loads(json.dumps(defaults.get(key)))) != new.get(key):
            names.append(key)
    return names


def _stage(plan: StagePlan, name: str, scale, out, resume, progress, stop_after) -> tuple[pd.DataFrame, dict]:
    """A program's stage table and timing, from disk if a resumed sweep already finished it."""
    stop_after_chunks = stop_after[1] if stop_after and stop_after[0] == name else None
    done = out / "stages" / f"{name}.csv"
    if resume and done.exists():
        say(f"{name}: done, read from {done}")
        return pd.read_csv(done), json.loads((out / "stages" / f"{name}.json").read_text())
    table, timing = run_stage(plan, scale, out / "checkpoints" / name, resume=resume, progress=progress,
                              stop_after_chunks=stop_after_chunks, name=name)  # fmt: skip
    with interrupts.deferred():  # the table, its timing and the checkpoints' removal go together
        if jax.process_index() == 0:
            results.atomic_write_table(done, table)
            results.atomic_write_json(out / "stages" / f"{name}.json", timing)
        shutil.rmtree(out / "checkpoints" / name, ignore_errors=True)  # the stage's table supersedes it
    return (pd.read_csv(done) if jax.process_index() == 0 else table), timing


# ---------------------------------------------------------------- command line


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="run experiments' grids x seeds, with the learning-rate search")
    p.add_argument("experiment", help="a name in experiments/, the path of an experiment file, a comma-separated "
                                      "list of them or 'all' (the paper's figures): several share programs, outputs in OUT/NAME/")  # fmt: skip
    p.add_argument("--scale", default="tiny", help=f"one of {', '.join(exp_mod.SCALES)}")
    p.add_argument("--tasks", default=None, help="comma-separated tasks: run only these of the experiments' tasks")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--resume", action="store_true", help="continue a killed sweep in --out")
    p.add_argument("--force", action="store_true", help="start anew in a non-empty --out")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first")
    p.add_argument("--envs-per-run", type=int, default=1, metavar="E",
                   help="opt-in protocol: E envs per run, rollout length / E each (the same transitions per "
                        "iteration, 1/E of the sequential steps); the paper's is 1")  # fmt: skip
    cli.add_mjx_solver(p)
    cli.add_mjx_linesearch_chunk(p)
    cli.add_mjx_impl(p)
    cli.add_start_pool(p)
    cli.add_clip_actions(p)


def experiments_named(spec: str) -> list[exp_mod.Experiment]:
    """`NAME`, `PATH`, `A,B,...` or `all` (every figure of the paper in experiments/) -> the experiments."""
    names = exp_mod.paper_experiments() if spec == "all" else [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise ValueError(f"no experiment in {spec!r}: give a name, a path, a comma-separated list or 'all'")
    return [exp_mod.load_experiment(n) for n in names]


def on_tasks(experiments: list[exp_mod.Experiment], tasks: tuple[str, ...], scale_name: str) -> list:
    """The experiments restricted to `tasks` (those that run none of them are left out)."""
    for task in tasks:
        if task not in envs.TASKS:
            raise ValueError(f"--tasks: unknown task {task!r}; allowed: {', '.join(envs.TASKS)}")
    kept = [r for r in (e.on_tasks(tasks, scale_name) for e in experiments) if r is not None]
    if not kept:
        runs = sorted({t for e in experiments for t in e.tasks_at(scale_name)})
        raise ValueError(f"--tasks {','.join(tasks)}: no experiment runs any of them at this scale (they run "
                         f"{', '.join(runs)})")  # fmt: skip
    return kept


def _sweep(args) -> int:
    if args.distributed:
        jax.distributed.initialize()
    experiments = experiments_named(args.experiment)
    if args.tasks:
        experiments = on_tasks(experiments, tuple(t.strip() for t in args.tasks.split(",") if t.strip()), args.scale)
    scale = exp_mod.with_options(exp_mod.get_scale(args.scale), envs_per_run=args.envs_per_run,
                                 mjx_solver=args.mjx_solver, mjx_linesearch_chunk=args.mjx_linesearch_chunk,
                                 mjx_impl=args.mjx_impl, start_pool=args.start_pool,
                                 clip_actions=args.clip_actions)  # fmt: skip
    tasks = list(dict.fromkeys(t for e in experiments for t in e.tasks_at(args.scale)))
    envs.check_mjx_options(tasks, "mjx", args.mjx_solver, args.mjx_linesearch_chunk, args.mjx_impl)
    if args.mjx_impl == "warp":
        check_warp_devices(len(jax.devices()))
    options = dict(scale=scale, resume=args.resume, force=args.force, progress=not args.no_progress,
                   plot=not args.no_plot)  # fmt: skip
    if len(experiments) == 1:
        tables = {experiments[0].name: run_sweep(experiments[0], args.scale, args.out, **options)}
    else:
        tables = run_sweeps(experiments, args.scale, args.out, **options)
    for experiment in experiments:
        table = tables[experiment.name]
        where = args.out if len(experiments) == 1 else args.out / experiment.name
        final = table[(table.stage == "final") & (table.iteration == table.iteration.max())]
        seeds = final.groupby(["task", "flip", "config"], sort=False)["seed"].nunique()
        summary = final.groupby(["task", "flip", "config"], sort=False)[experiment.metric].mean()
        print(f"{experiment.name}: final {experiment.metric}, mean over {_count(seeds)} seeds per configuration "
              f"(the last iteration of the final stage):\n{summary.to_string()}")  # fmt: skip
        print(f"{experiment.name}: results in {where / 'results.csv'}, chosen learning rates in "
              f"{where / 'chosen_lr.csv'}, configuration in {where / 'config.json'}")  # fmt: skip
        figures = sorted((where / "plots").glob("*.png")) if not args.no_plot else []
        if figures:
            print(f"{experiment.name}: figures {', '.join(str(f) for f in figures)}")
    if args.scale in exp_mod.NOT_PAPER_PROTOCOL:
        print(f"scale {args.scale}: {exp_mod.NOT_PAPER_PROTOCOL[args.scale]}")
    return 0


def _count(values: pd.Series) -> str:
    """`n`, or `a-b` where the configurations have different counts."""
    low, high = int(values.min()), int(values.max())
    return f"{low}" if low == high else f"{low}-{high}"


cli.register("sweep", _add_sweep, _sweep)
