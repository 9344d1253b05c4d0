"""Several experiments' runs in shared programs: merge their plans, split the table back.

Every program of the paper's protocol is at least 2e6 sequential env steps long, whatever
its run count, and on the GPU an env step costs nearly the same at 150 runs as at 1,050
(BENCHMARKS.md).  So fewer, larger programs cost less than many small ones.  Plans of one
(task, stage) whose shapes are equal (`StaticConfig`: FHTD's critic heads, TD-Ex's branch
successors) merge into one program, and a run two experiments share
(the same hyper-parameters and seed; e.g. td-vs-mc's configurations are also in ppo-gamma and
ppo-td-gamma, aux-episode-length is aux on ant) runs once.  Each run computes what it would
compute in its own experiment's program: under `vmap` a run's values do not depend on the
other runs (up to float reassociation between batch sizes, as for sharding).  The flip step is a
traced hyper-parameter, not a shape, so flipped and unflipped plans share a program.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import jax
import numpy as np
import pandas as pd

from discount_jax import config as cfg
from discount_jax import envs
from discount_jax.plan import StagePlan

RUN_COLUMNS = ("run", "config", "flip", "seed", "lr_actor", "critic_lr_ratio")  # a plan's `runs` columns


def run_keys(hparams: cfg.HParams, seeds: np.ndarray) -> list[bytes]:
    """One key per run: its hyper-parameters' bytes and its seed (equal keys compute equal runs)."""
    leaves = [np.asarray(leaf) for leaf in jax.tree.leaves(hparams)]
    return [b"".join(leaf[i].tobytes() for leaf in leaves) + np.int64(seed).tobytes() for i, seed in enumerate(seeds)]


def by_shapes(plans: Mapping[str, StagePlan]) -> dict[cfg.StaticConfig, dict[str, StagePlan]]:
    """Plans grouped by their program's shapes (the static config), in first-seen order."""
    groups: dict[cfg.StaticConfig, dict[str, StagePlan]] = {}
    for name, plan in plans.items():
        groups.setdefault(plan.static, {})[name] = plan
    return groups


def merge_plans(plans: Mapping[str, StagePlan]) -> tuple[StagePlan, dict[str, np.ndarray]]:
    """One plan with each distinct run of `plans` once, and where each plan's runs are in it.

    Returns `(merged, members)`: `members[name][i]` is the merged run of run `i` of
    `plans[name]`.  A merged run keeps the labels of the first plan that has it.
    """
    first = next(iter(plans.values()))
    for name, plan in plans.items():
        if plan.static != first.static or (plan.task, plan.stage) != (first.task, first.stage):
            raise ValueError(
                f"plan {name!r} ({plan.task} {plan.stage}, {plan.static}) cannot share a program with "
                f"({first.task} {first.stage}, {first.static}): task, stage and shapes must be equal"
            )
    index: dict[bytes, int] = {}
    sources: list[tuple[str, int]] = []
    members = {}
    for name, plan in plans.items():
        where = []
        for i, key in enumerate(run_keys(plan.hparams, plan.runs.seed.to_numpy())):
            if key not in index:
                index[key] = len(sources)
                sources.append((name, i))
            where.append(index[key])
        members[name] = np.asarray(where, np.int64)
    runs = pd.DataFrame([plans[name].runs.iloc[i] for name, i in sources]).reset_index(drop=True)
    runs["run"] = np.arange(len(runs))
    leaves = {name: jax.tree.leaves(plan.hparams) for name, plan in plans.items()}
    treedef = jax.tree.structure(first.hparams)
    stacked = [np.stack([np.asarray(leaves[name][k])[i] for name, i in sources]) for k in range(treedef.num_leaves)]
    hparams = jax.tree.unflatten(treedef, stacked)
    cfg.check_hparams(hparams, first.static)
    runs = runs.astype(first.runs.dtypes.to_dict())
    return dataclasses.replace(first, runs=runs, hparams=hparams), members


def split_table(table: pd.DataFrame, runs: pd.DataFrame, where: np.ndarray) -> pd.DataFrame:
    """The rows of a merged stage table for one plan's runs, relabelled with that plan's `runs`.

    `table` has one row per (merged run, iteration), run-major (`plan.stage_table`).
    """
    n_iter = int(table.iteration.max())
    rows = (np.asarray(where)[:, None] * n_iter + np.arange(n_iter)).reshape(-1)
    part = table.iloc[rows].reset_index(drop=True)
    for column in RUN_COLUMNS:
        part[column] = np.repeat(runs[column].to_numpy(), n_iter)
    return part


def flips(hparams: cfg.HParams) -> bool:
    """Whether any run of `hparams` flips its reward (a `t0` other than `envs.NO_FLIP`)."""
    return bool(np.any(np.asarray(hparams.flip_t0) != envs.NO_FLIP))


def program_name(task: str, stage: str, static: cfg.StaticConfig, flipped: bool) -> str:
    """`TASK-STAGE-hH-nN[-flip]`: a merged program's name (stage files, checkpoints, `stop_after`); `-flip`
    where any of its runs flips (`flips`)."""
    return f"{task}-{stage}-h{static.h_max}-n{static.n_max}" + ("-flip" if flipped else "")
