"""A stage run to its table: its program driven from Python in chunks of iterations, checkpointed, resumable.

Each chunk is one call of the stage's compiled program (`programs`); between calls the metrics come back to
the host and a progress bar moves (`Runs.step`: `dj.run` drives its seeds with the same pieces, without
checkpoints), and every few chunks the state and metrics so far are checkpointed
(`checkpoints`), so that a resumed stage continues from its last checkpoint to the same results as an
uninterrupted run.  A finished stage's table and timing are written to `OUT/stages/NAME.csv` and `.json`
(and its checkpoints removed), and a resumed sweep reads them instead of running the stage again.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from discount_jax import experiment as exp_mod
from discount_jax import interrupts, programs, results
from discount_jax.checkpoints import Checkpoints
from discount_jax.plan import StagePlan, read_stage_table, stage_table
from discount_jax.progress import progress_bar, say, update_bar
from discount_jax.train import chunk_length


class SweepInterrupted(RuntimeError):
    """Raised by the `stop_after_chunks` hook (tests use it to simulate a kill)."""


class TimeLimitReached(RuntimeError):
    """A stage stopped at a chunk boundary because its next chunk would end after the time limit; its state up
    to that boundary is checkpointed, so a resume continues there."""


def past(deadline: float | None, next_chunk_s: float | None) -> bool:
    """Whether a chunk expected to take `next_chunk_s` (unknown: 0) would end after `deadline` (`time.monotonic`)."""
    return deadline is not None and time.monotonic() + (next_chunk_s or 0.0) > deadline


@dataclasses.dataclass
class Runs:
    """A program's runs on the devices, between two chunks: its compiled chunk, its state and its metrics so far.

    `buffer` holds every metric as `[padded runs, iterations]` float64 (NaN where not run yet): with `state`,
    what a checkpoint saves (`saved`), so that its structure is the same for every program.
    """

    compiled: Any
    state: Any
    hparams: Any  # sharded, padded
    buffer: dict[str, np.ndarray]
    dtypes: dict[str, np.dtype]  # each metric's own dtype, as the program returns it
    chunk: int
    n_chunks: int
    n_runs: int
    devices: int
    compile_s: float

    def step(self, c: int, bar) -> float:
        """Runs chunk `c` (0-based) into the buffer, moves `bar` with the runs' latest mean return; its seconds."""
        start = time.perf_counter()
        self.state, metrics = self.compiled(self.state, self.hparams)
        metrics = programs.fetch(interrupts.wait_ready(metrics))
        span = slice(c * self.chunk, (c + 1) * self.chunk)
        for k, v in metrics.items():
            self.buffer[k][:, span] = np.asarray(v)
        update_bar(bar, self.chunk, self.buffer["episode_return"][: self.n_runs, span.stop - 1])
        return time.perf_counter() - start

    def saved(self) -> dict[str, Any]:
        """What a checkpoint holds (and a restore's target): the state and the metrics buffer."""
        return {"state": self.state, "metrics": self.buffer}

    def metrics(self, *, own_dtypes: bool = False) -> dict[str, np.ndarray]:
        """The real runs' metrics `[runs, iterations]`: float64, or each in the dtype the program returns it."""
        return {k: v[: self.n_runs].astype(self.dtypes[k]) if own_dtypes else v[: self.n_runs]
                for k, v in self.buffer.items()}  # fmt: skip


def start(static, hparams, seeds, chunk: int, *, name: str, show: bool = True, sized: bool = False) -> Runs:
    """Runs of stacked `hparams` `[R]`, one per seed of `seeds`, compiled for chunks of `chunk` iterations
    (`programs.program`: cached, sharded over the devices, on warp sized for them) and initialised.

    Both drivers start here: a sweep's stage (`run_stage`) and `dj.run`.  `show`: announce the compile;
    `sized`: on warp, `static` is sized for the runs already (`programs.program_static`).
    """
    n_runs = len(seeds)
    mesh = programs.mesh()
    keys = np.stack([np.asarray(jax.random.PRNGKey(int(s))) for s in seeds])
    hp = programs.shard(programs.pad_runs(hparams, mesh.size), mesh)
    keys = programs.shard(programs.pad_runs(keys, mesh.size), mesh)
    init, step, compiled, compile_s = programs.program(static, chunk, hp, keys, name=name, n_runs=n_runs, show=show,
                                                      sized=sized)
    state = init(hp, keys)
    padded = n_runs + (-n_runs) % mesh.size
    shapes = jax.eval_shape(step, state, hp)[1]
    iterations = static.num_iterations
    buffer = {k: np.full((padded, iterations), np.nan, np.float64) for k in shapes}
    return Runs(compiled, state, hp, buffer, {k: v.dtype for k, v in shapes.items()}, chunk, iterations // chunk,
                n_runs, mesh.size, compile_s)  # fmt: skip


def run_stage(
    plan: StagePlan,
    scale: exp_mod.Scale,
    checkpoint_dir: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_after_chunks: int | None = None,
    name: str | None = None,
    deadline: float | None = None,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Runs one stage's program in chunks; returns its tidy table and timings.

    SIGINT and SIGTERM (`interrupts`) stop it between chunks or inside one, never inside a checkpoint's
    write; the `Interrupted` it raises says which chunk was running.  With a `deadline` (`time.monotonic`),
    it stops before a chunk that would end after it (the last chunk's time as the estimate), checkpoints the
    state at that boundary and raises `TimeLimitReached`: no finished chunk is lost.  Each call's compile
    and run time is kept beside the checkpoints (`calls.json`), so a stage resumed across calls and machines
    reports the times of all of them.
    """
    name = name or f"{plan.task}-{plan.stage}"
    chunk = chunk_length(plan.static.num_iterations, scale.chunk_iterations)
    try:
        runs = start(plan.static, plan.hparams, plan.runs.seed, chunk, name=name)
    except interrupts.Interrupted as stop:
        raise stop.at(f"compiling {name}")
    n_chunks, n_runs, compile_s = runs.n_chunks, runs.n_runs, runs.compile_s
    checkpoints = Checkpoints(checkpoint_dir)
    calls_file = checkpoint_dir / "calls.json"
    calls = json.loads(calls_file.read_text())["calls"] if resume and calls_file.is_file() else []
    first = 0
    if resume and checkpoints.latest() is not None:
        first = int(checkpoints.latest())
        restored = checkpoints.restore(first, runs.saved())
        runs.state, runs.buffer = restored["state"], {k: np.asarray(v) for k, v in restored["metrics"].items()}
        say(f"{name}: resuming at chunk {first + 1} of {n_chunks} (its checkpoint after chunk {first})")

    bar = progress_bar(plan.static.num_iterations, f"{name} ({n_runs} runs)", progress, first * chunk)
    started = time.perf_counter()
    c, saved, chunk_s = first, first, None
    try:
        for c in range(first, n_chunks):
            if past(deadline, chunk_s):
                if c > saved:
                    checkpoints.save(c, runs.saved())
                _record_call(calls_file, calls, compile_s, time.perf_counter() - started, first, c)
                raise TimeLimitReached(f"{name}: stopped at the time limit after chunk {c} of {n_chunks} "
                                       f"(checkpointed)")  # fmt: skip
            chunk_s = runs.step(c, bar)
            done = c + 1
            if done < n_chunks and done % scale.checkpoint_every == 0:
                checkpoints.save(done, runs.saved())
                saved = done
            if stop_after_chunks is not None and done >= stop_after_chunks and done < n_chunks:
                raise SweepInterrupted(f"stopped after chunk {done} of {n_chunks}")
    except interrupts.Interrupted as stop:
        raise stop.at(f"{name}, chunk {c + 1} of {n_chunks}")
    finally:
        bar.close()
        checkpoints.close()
    run_s = time.perf_counter() - started
    final_state = programs.fetch(runs.state)
    table = stage_table(plan, runs.metrics(), np.asarray(final_state.diverged_at)[:n_runs])
    calls = _record_call(None, calls, compile_s, run_s, first, n_chunks)
    timing = dict(compile_s=compile_s, run_s=run_s, runs=n_runs, devices=runs.devices, chunk_iterations=chunk,
                  calls=calls, total_run_s=sum(c["run_s"] for c in calls),
                  total_compile_s=sum(c["compile_s"] for c in calls))  # fmt: skip
    return table, timing


def _record_call(path: Path | None, calls: list, compile_s: float, run_s: float, first: int, last: int) -> list:
    """`calls` with this call's times and chunks (from `first` to `last`), written to `path` if given."""
    calls = [*calls, dict(compile_s=compile_s, run_s=run_s, chunks=[first, last], device=results.device_description(),
                          date=time.strftime("%Y-%m-%d"))]  # fmt: skip
    if path is not None and jax.process_index() == 0:
        results.atomic_write_json(path, {"calls": calls})
    return calls


def stage_result(
    plan: StagePlan, name: str, scale: exp_mod.Scale, out: Path, *, resume: bool, progress: bool,
    stop_after: tuple[str, int] | None, deadline: float | None = None,
) -> tuple[pd.DataFrame, dict]:  # fmt: skip
    """Program `name`'s stage table and timing, from `out/stages/` if a resumed sweep already finished it.

    `stop_after=(name, n)` stops this program after chunk `n` (`SweepInterrupted`).
    """
    stop_after_chunks = stop_after[1] if stop_after and stop_after[0] == name else None
    done = out / "stages" / f"{name}.csv"
    if resume and done.exists():
        say(f"{name}: done, read from {done}")
        return read_stage_table(done), json.loads((out / "stages" / f"{name}.json").read_text())
    if past(deadline, 0.0):  # compiling now would be time lost: the next call compiles it again
        raise TimeLimitReached(f"{name}: not started, the time limit has passed")
    table, timing = run_stage(plan, scale, out / "checkpoints" / name, resume=resume, progress=progress,
                              stop_after_chunks=stop_after_chunks, name=name, deadline=deadline)  # fmt: skip
    with interrupts.deferred():  # the table, its timing and the checkpoints' removal go together
        if jax.process_index() == 0:
            results.atomic_write_table(done, table)
            results.atomic_write_json(out / "stages" / f"{name}.json", timing)
        shutil.rmtree(out / "checkpoints" / name, ignore_errors=True)  # the stage's table supersedes it
    return (read_stage_table(done) if jax.process_index() == 0 else table), timing
