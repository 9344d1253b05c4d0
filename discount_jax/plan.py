"""What a sweep runs: per task and stage, the plan of one program's runs, and the table of their results.

A sweep runs two stages per task (`STAGES`): the learning-rate search (every configuration x flip x
learning-rate pair x search seed) and the final stage (every configuration x flip at the pair the search
chose x the final seeds, disjoint from the search's).  A stage is one compiled program over all its runs,
so its plan holds one row per run and the runs' hyper-parameters stacked, and `static_for` gives the
shapes that program needs (the largest FHTD horizon and TD-Ex extra count of its configurations).  The
stage's results come back as one tidy table, one row per (run, iteration) (`stage_table`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from discount_jax import config as cfg
from discount_jax import experiment as exp_mod
from discount_jax import variants
from discount_jax.checks import readable

STAGES = ("search", "final")


@dataclasses.dataclass
class StagePlan:
    """The runs of one (task, stage) program: one row per run, and their stacked inputs."""

    task: str
    stage: str
    static: cfg.StaticConfig
    runs: pd.DataFrame  # run, config, flip, seed, lr_actor, critic_lr_ratio
    hparams: cfg.HParams  # stacked [R]


def static_for(experiment: exp_mod.Experiment, scale: exp_mod.Scale, task: str) -> cfg.StaticConfig:
    """Shapes of a task's program: `h_max`/`n_max` from its largest horizon (FHTD targets) and extra count."""
    h_max = n_max = 0
    for config in experiment.configs:
        options = {**cfg.HPARAM_DEFAULTS, **dict(config.options)}
        row = variants.variant(config.algorithm)
        h_max = max(h_max, variants.fhtd_heads(row, options["horizon"], options["fhtd_param"]))
        if row.extra_transitions:
            n_max = max(n_max, options["n_extra"])
    return cfg.StaticConfig(task=task, h_max=h_max, n_max=n_max, **scale.static_options())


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


# The table's float hyper-parameters that come from the traced float32 arrays (`hparams_table`); the learning
# rates (`cfg.SEARCHED`) come from the plan's own values.
TRACED_FLOATS = tuple(n for n in cfg.HPARAM_FIELDS if n not in (*cfg.INT_FIELDS, *cfg.SEARCHED))


def read_stage_table(path) -> pd.DataFrame:
    """A stage table as `stage_table` makes it now, also one written before its floats read as given.

    Earlier versions wrote the float32 hyper-parameters widened to float64 (`gamma_critic`
    0.9900000095367432); read back as float32 and written as their shortest decimal (`checks.readable`),
    they are the values this version writes (0.99), so a resumed sweep's table is of one kind.
    """
    table = pd.read_csv(path)
    for name in TRACED_FLOATS:
        if name in table:
            table[name] = [readable(v) for v in table[name].to_numpy(np.float32)]
    return table


def stage_table(plan: StagePlan, metrics: dict[str, np.ndarray], diverged_at: np.ndarray) -> pd.DataFrame:
    """One row per (run, iteration): the run's configuration, seed, stage, hyper-parameters and metrics.

    `metrics` are `[R, I]` per name, `diverged_at` the train state's `[R]` (0-based, -1: never), which the
    table holds 1-based.
    """
    n_runs, n_iter = next(iter(metrics.values())).shape
    runs = plan.runs.copy()
    params = pd.DataFrame(cfg.hparams_table(plan.hparams)).drop(columns=list(cfg.SEARCHED))  # the plan's own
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
