"""A sweep's checkpoints: each unfinished stage's train state and metrics so far, in `OUT/checkpoints/STAGE/`.

A stage saves an orbax checkpoint every few chunks and keeps the two latest, so that a latest one that
cannot be read costs one checkpoint interval, not the stage.  Before a resumed sweep compiles anything,
every unfinished stage's latest checkpoint is read whole (`check_checkpoints`): one whose write was cut
short is discarded aloud, one that cannot be read stops the sweep with what to delete.  A finished
stage's table (`OUT/stages/STAGE.csv`) supersedes its checkpoints.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from discount_jax import interrupts
from discount_jax.progress import say

UNFINALISED = "*.orbax-checkpoint-tmp*"  # orbax's name for a checkpoint whose write did not finish


class CheckpointError(RuntimeError):
    """A stage's latest checkpoint cannot be read: which stage, which path, and what to delete to go on."""


class Checkpoints:
    """Orbax checkpoints of a stage: the train state, the metrics so far and the chunk counter."""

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
        checkpoints = Checkpoints(directory)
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


def discard_unfinalised(directory: Path) -> None:
    """Removes the checkpoints of `directory` whose write never finished, with one line for each."""
    if not directory.is_dir():
        return
    for tmp in sorted(directory.glob(UNFINALISED)):
        say(f"{directory.name}: discarding an unfinalised checkpoint ({tmp.name}: its write was cut short)")
        shutil.rmtree(tmp, ignore_errors=True)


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
