"""A sweep's directory: the identity it records in `sweep.json`, and which sweep may resume there.

A sweep writes its identity (experiments, scale, the scale's values, the start scheme, the tasks) before it
runs anything; `--resume` continues only a sweep of the same identity, so that a typo in a flag never mixes
two sweeps' runs in one directory.  Options that change how values are computed but not the values
(`SAME_VALUES`) may differ.  A scale option added after a sweep began is absent from its marker and counts as
its default then (`ABSENT_MEANS`, else its `Scale` default).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Sequence

import jax

from discount_jax import envs, experiment as exp_mod, results
from discount_jax.checkpoints import check_checkpoints

SAME_VALUES = {"mjx_linesearch_chunk"}  # scale options a resumed sweep may change: same values (linesearch.py)
# Scale options whose default changed after they were added: absent from a marker means the old default.
# (`start_pool` was 0 before it had a default of None, a pool of 8 on the MuJoCo tasks; actions were
# unclipped before `clip_actions` existed.)
ABSENT_MEANS = {"start_pool": 0, "clip_actions": False}


def identity(experiments: Sequence[exp_mod.Experiment], scale_name: str, scale: exp_mod.Scale) -> dict:
    """What `sweep.json` records of a sweep: a resume must match it (`_differences`)."""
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


def prepare(out: Path, identity: dict, *, resume: bool, force: bool) -> None:
    """Readies `out` for the sweep of `identity`: refuses another sweep's directory, checks a resumed sweep's
    checkpoints before anything compiles, clears a forced one, and writes the marker."""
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
