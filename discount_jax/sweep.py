"""Sweeps: experiments' grids x seeds at a scale, per task one compiled program per stage, and their outputs.

A sweep of experiments at a scale runs, per task:

1. the learning-rate search: every configuration x learning-rate pair x search seeds, one program
   (`plan`); each experiment chooses, per configuration, the pair its search runs did best at
   (`selection`);
2. the final stage: every configuration at its chosen learning rates x the final seeds (disjoint from the
   search's), one program.

Each program runs in chunks under a progress bar and is checkpointed (`runner`); `resume=True` continues a
killed sweep from its last checkpoints to the same results as an uninterrupted run, if the directory holds
the same sweep (`resume`).

Several experiments run in shared programs: per task and stage, their plans of equal shapes are one
program, and a run two experiments share runs once (`merge`).  One experiment writes its outputs
(`results.csv`, `chosen_lr.csv`, `config.json`, plots) in `OUT`, its programs named `TASK-STAGE`; several
write theirs in `OUT/NAME/`, their programs named `TASK-STAGE-hH-nN[-flip]`.  Those names are the stage
files and checkpoints of `OUT`, so a sweep resumes under the names it began with.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Sequence

import jax
import pandas as pd

from discount_jax import cli
from discount_jax import envs, experiment as exp_mod, interrupts, merge, results
from discount_jax.plan import STAGES, plan_stage
from discount_jax.plan import StagePlan, stage_table  # noqa: F401 - `sweep.StagePlan`, `sweep.stage_table` for tests
from discount_jax.programs import check_warp_devices
from discount_jax.resume import identity, prepare
from discount_jax.runner import stage_result
from discount_jax.selection import choose_learning_rates, chosen_pairs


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
    """Runs every task's search and final stage of `experiments`; returns each one's results table by name.

    One experiment writes `results.csv`, `chosen_lr.csv` and `config.json` in `out`; several write theirs in
    `out/NAME/` and share programs (`merge`), each still choosing its own learning rates from its own search
    runs.  `stop_after=(PROGRAM, n)` raises `runner.SweepInterrupted` after chunk `n` of that program (after
    its checkpoint): a kill, for tests of `resume`.
    """
    names = [e.name for e in experiments]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"run_sweeps needs distinct experiments, got {names}")
    scale = scale or exp_mod.get_scale(scale_name)
    out = Path(out)
    merged = len(experiments) > 1
    recorded = identity(experiments, scale_name, scale)
    prepare(out, recorded, resume=resume, force=force)
    started = time.perf_counter()
    tables = {}
    with interrupts.polled():  # SIGINT and SIGTERM are raised at the runner's polls (`interrupts`)
        done = _run_programs(experiments, scale_name, scale, out, resume, progress, stop_after, merged=merged)
        for e in experiments:
            where, written = out, recorded
            if merged:
                where, written = out / e.name, {**recorded, "experiment": e.name,
                                                "merged_with": [n for n in names if n != e.name]}  # fmt: skip
            tables[e.name] = _write_experiment(where, e, written, done[e.name], started, plot)
    return tables


def run_sweep(experiment: exp_mod.Experiment, scale_name: str, out: Path, **options) -> pd.DataFrame:
    """One experiment's sweep, its outputs in `out` (`run_sweeps` with its options); returns its results table."""
    return run_sweeps([experiment], scale_name, out, **options)[experiment.name]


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
                table, timing = stage_result(program, name, scale, out, resume=resume, progress=progress,
                                             stop_after=stop_after)  # fmt: skip
                for e_name, plan in group.items():
                    done[e_name].tables.append(merge.split_table(table, plan.runs, where[e_name]))
                    done[e_name].stages[name] = timing
            if stage == "search":
                for e in members:
                    best = choose_learning_rates(done[e.name].tables[-1], e.selection)
                    best.insert(0, "task", task)
                    done[e.name].chosen.append(best)
                    chosen[e.name] = chosen_pairs(best)
    return done


def _write_experiment(out: Path, experiment, recorded: dict, done: _Done, started: float, plot: bool) -> pd.DataFrame:
    """An experiment's `results.csv`, `chosen_lr.csv`, `config.json` (and plots) in `out`."""
    table = pd.concat(done.tables, ignore_index=True)
    table.insert(0, "experiment", experiment.name)
    with interrupts.deferred():
        if jax.process_index() == 0:
            _write_outputs(out, experiment, recorded, done, table, started)
    if plot and jax.process_index() == 0:
        from discount_jax import plots

        plots.plot_dir(out, force=True)
    return table


def _write_outputs(out: Path, experiment, recorded: dict, done: _Done, table: pd.DataFrame, started: float) -> None:
    """`results.csv`, `chosen_lr.csv` and `config.json` (the sweep's identity and more), each written atomically."""
    results.atomic_write_table(out / "results.csv", table)
    results.atomic_write_table(out / "chosen_lr.csv", pd.concat(done.chosen, ignore_index=True))
    results.atomic_write_json(out / "config.json", {
        **recorded, "title": experiment.title, "metric": experiment.metric, "selection": experiment.selection,
        "tasks": list(dict.fromkeys(table.task)), "configs": [dataclasses.asdict(c) for c in experiment.configs],
        "flips": list(experiment.flips), "versions": results.package_versions(),
        "device": results.device_description(), "stages": done.stages,
        "wall_time_s": time.perf_counter() - started,
    })  # fmt: skip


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
