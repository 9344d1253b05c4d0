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

from discount_jax import experiment as exp_mod
from discount_jax import interrupts, merge, results
from discount_jax.plan import STAGES, plan_stage
from discount_jax.plan import StagePlan, stage_table  # noqa: F401 - `sweep.StagePlan`, `sweep.stage_table` for tests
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
    time_budget: float | None = None,
) -> dict[str, pd.DataFrame]:
    """Runs every task's search and final stage of `experiments`; returns each one's results table by name.

    One experiment writes `results.csv`, `chosen_lr.csv` and `config.json` in `out`; several write theirs in
    `out/NAME/` and share programs (`merge`), each still choosing its own learning rates from its own search
    runs.  `stop_after=(PROGRAM, n)` raises `runner.SweepInterrupted` after chunk `n` of that program (after
    its checkpoint): a kill, for tests of `resume`.  `time_budget` (seconds from now) stops the sweep at the
    last chunk boundary before it, checkpointed (`runner.TimeLimitReached`): finished stages stay in
    `out/stages/`, and a resume continues where it stopped.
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
    deadline = None if time_budget is None else time.monotonic() + time_budget
    tables = {}
    with interrupts.polled():  # SIGINT and SIGTERM are raised at the runner's polls (`interrupts`)
        done = _run_programs(experiments, scale_name, scale, out, resume, progress, stop_after, deadline)
        for e in experiments:
            where, written = out, recorded
            if merged:
                where, written = out / e.name, {**recorded, "experiment": e.name,
                                                "merged_with": [n for n in names if n != e.name]}  # fmt: skip
            tables[e.name] = _write_experiment(where, e, written, done[e.name], started, plot)
    return tables


@dataclasses.dataclass
class _Done:
    """One experiment's share of a sweep's programs."""

    tables: list = dataclasses.field(default_factory=list)  # its search and final tables, per task
    chosen: list = dataclasses.field(default_factory=list)  # its chosen learning rates, per task
    stages: dict = dataclasses.field(default_factory=dict)  # program name -> timing, of the programs it ran in


def _run_programs(experiments, scale_name, scale, out, resume, progress, stop_after, deadline) -> dict[str, _Done]:
    """Per task: every search program, the learning-rate choice, every final program."""
    done = {e.name: _Done() for e in experiments}
    merged = len(experiments) > 1  # the programs' names: `merge.program_name`, which says their shapes
    tasks = list(dict.fromkeys(t for e in experiments for t in e.tasks_at(scale_name)))
    for task in tasks:
        members = [e for e in experiments if task in e.tasks_at(scale_name)]
        chosen: dict[str, dict | None] = {e.name: None for e in members}
        for stage in STAGES:
            plans = {e.name: plan_stage(e, scale, task, stage, chosen[e.name]) for e in members}
            for group in merge.by_shapes(plans).values():
                program, where = merge.merge_plans(group)
                flipped = merge.flips(program.hparams)
                name = merge.program_name(task, stage, program.static, flipped) if merged else f"{task}-{stage}"
                table, timing = stage_result(program, name, scale, out, resume=resume, progress=progress,
                                             stop_after=stop_after, deadline=deadline)  # fmt: skip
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
