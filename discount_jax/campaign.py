"""The reproduction campaign: every (experiment, task) of the paper's figures at the protocol its claims need,
in the order that buys the most claims per GPU minute, each job's state derived from the committed files.

A job is one sweep, `discount-jax sweep EXPERIMENT --scale SCALE --tasks TASK --start-pool 0 [--configs ...]`: a
learning-rate search stage and a final stage, each one compiled program, over the experiment's configurations or
a part of them (`parts`: as many as keep a stage's state small enough to travel to and from the GPU machine).  Claims 4-7 rest on TD targets, which the number of envs per
run does not change, so their experiments run at `fast` (16 envs per run); claims 1-3, 9 and 10 rest on
PPO's MC critic, which `fast` turns into a nearly n-step one (SPEC §6), so theirs run at the paper's one-env
protocol (`paper-500k`, a quarter of the paper's steps).  Experiments whose runs another job already makes
are covered by it: `td-vs-mc`'s two configurations are in `ppo-gamma` and `ppo-td-gamma` (the report matches
configurations, not experiment names), `aux-episode-length` is `aux` on ant read by episode length.

A job's committed files, under `reproduction/SCALE/EXPERIMENT/TASK/` (a part's in its `cPOSITIONS/` below):

    sweep.json                  the sweep's identity, which a resume must match
    stages/TASK-STAGE.csv.gz    each finished stage's table, thinned to 100 iterations per run (the last kept)
    stages/TASK-STAGE.json      its timing: compile and run time of every call, device, date; the commit
    config.json, chosen_lr.csv, results.csv.gz    once both stages are done (`results.compact_results`)

so a job is "to do", "search done" or "done" by what is there.  `restore_sweep` rebuilds a sweep directory
from them (a finished search is read, not run again), and `ingest` turns a sweep directory brought back from
the GPU into them.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import shutil
from pathlib import Path
from typing import Iterable, Sequence

import jax
import numpy as np
import pandas as pd

from discount_jax import config as cfg
from discount_jax import experiment as exp_mod, results
from discount_jax.plan import STAGES, static_for

ONE_ENV_SCALE = "paper-500k"
# Claim -> (scale, experiments that give it data), SPEC §6 and §8.
CLAIMS = {
    "1": (ONE_ENV_SCALE, ("ppo-gamma",)),
    "2": (ONE_ENV_SCALE, ("ppo-gamma", "ppo-td-gamma")),
    "3": (ONE_ENV_SCALE, ("ppo-td-gamma",)),
    "4": ("fast", ("td-ex-0.99",)),
    "5": ("fast", ("td-ex-1",)),
    "6": ("fast", ("fhtd-p1",)),
    "7": ("fast", ("fhtd-p2", "ppo-td-gamma")),
    "9": (ONE_ENV_SCALE, ("aux",)),
    "10": (ONE_ENV_SCALE, ("aux",)),
}
# Paper figures whose runs a job of another experiment makes: experiment -> (its source, what it reads).
COVERED = {"td-vs-mc": "ppo-gamma and ppo-td-gamma (its two configurations)",
           "aux-episode-length": "aux on ant (its metric: episode length)"}  # fmt: skip
FIRST_TASKS = ("ant", "halfcheetah")  # every claim on these two before the other four
# MJX's implementation per task on the GPU: MuJoCo Warp where it is faster and agrees with JAX
# (BENCHMARKS.md, "Throughput"); walker2d on warp is suspect on the GPU, and Gym's contact terms of ant and the
# humanoids need MJX's JAX implementation, so JAX for those.
GPU_IMPL = {"halfcheetah": "warp", "hopper": "warp"}
THINNED_POINTS = 100
COSTS = "campaign/costs.csv"  # measured per-step and per-iteration times, relative to the reproduction root
IN_FLIGHT = "in-flight"  # an unfinished job's state brought back from the GPU: NAME.tar.xz.aa, .ab, ...


@dataclasses.dataclass(frozen=True)
class Job:
    """One sweep of the campaign: an experiment on one task at one scale, or a part of its configurations
    (`configs`: their positions in the experiment; empty: all)."""

    scale: str
    experiment: str
    task: str
    claims: tuple[str, ...]
    configs: tuple[int, ...] = ()

    @property
    def name(self) -> str:
        part = f"-c{'.'.join(map(str, self.configs))}" if self.configs else ""
        return f"{self.scale}-{self.experiment}-{self.task}{part}"

    @property
    def path(self) -> Path:
        where = Path(self.scale) / self.experiment / self.task
        return where / f"c{'.'.join(map(str, self.configs))}" if self.configs else where

    @property
    def impl(self) -> str:
        return GPU_IMPL.get(self.task, "jax")

    def experiment_part(self) -> exp_mod.Experiment:
        """The job's experiment on its task, restricted to its configurations."""
        experiment = exp_mod.load_experiment(self.experiment).on_tasks((self.task,), self.scale)
        return experiment.on_configs([str(i) for i in self.configs]) if self.configs else experiment

    def sweep_args(self) -> list[str]:
        """The `discount-jax sweep` arguments of this job (without `--out`): its start pool is off, so that a
        stage's state is small enough to come back from the GPU machine and go again (`STATE_BUDGET`)."""
        args = ["sweep", self.experiment, "--scale", self.scale, "--tasks", self.task, "--start-pool", "0"]
        args += ["--configs", ",".join(map(str, self.configs))] if self.configs else []
        return args + (["--mjx-impl", self.impl] if self.impl != "jax" else [])


# A stage's checkpoint (train state and metrics so far) must come back from the GPU machine in one call and be
# carried in again beside the wheels (64 MiB a call, each way): a part of an experiment holds at most this much
# raw state (orbax compresses it to about two thirds: 17 MB for 90 one-env ant runs, BENCHMARKS.md).
STATE_BUDGET = 30 * 2**20
METRIC_BYTES = 16 * 8  # per run and iteration: the metrics kept in the checkpoint, float64
# One run's train state without the start pool, in bytes, per task: (one env and no FHTD head, each more env,
# each FHTD head).  Shapes only, so they change only with the model or the state's layout: `measure_state_bytes`
# gives them, and a test checks ant's against it.
STATE_BYTES = {
    "halfcheetah": (153_369, 11_732, 780), "walker2d": (151_229, 9_592, 780), "hopper": (132_369, 4_796, 780),
    "ant": (266_489, 13_044, 780), "humanoid": (645_341, 22_232, 780), "humanoidstandup": (655_037, 31_928, 780),
}


def measure_state_bytes(task: str) -> tuple[int, int, int]:
    """`STATE_BYTES[task]`, from the shapes of the train state `train.make_trainer` initialises (nothing runs)."""
    from discount_jax import envs
    from discount_jax.train import make_trainer

    def size(num_envs: int, h_max: int) -> int:
        static = cfg.StaticConfig(task=task, total_steps=2048, rollout_length=2048 // num_envs, num_envs=num_envs,
                                  h_max=h_max, env=envs.EnvConfig(start_pool=0))  # fmt: skip
        hp = jax.tree.map(lambda x: x[0], cfg.stack_hparams([cfg.hparams("ppo")]))
        state = jax.eval_shape(make_trainer(static).init, hp, jax.random.PRNGKey(0))
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state))

    one = size(1, 0)
    return one, size(2, 0) - one, size(1, 1) - one


def state_bytes(static: cfg.StaticConfig) -> int:
    """Bytes of one run's checkpoint in a program of `static` (without a start pool): state and metrics."""
    one, per_env, per_head = STATE_BYTES[static.task]
    return one + (static.num_envs - 1) * per_env + static.h_max * per_head + static.num_iterations * METRIC_BYTES


def parts(scale: str, experiment: exp_mod.Experiment, task: str) -> list[tuple[int, ...]]:
    """The experiment's configurations cut, in order, into parts whose larger stage holds at most
    `STATE_BUDGET` of state (the whole experiment, `[()]`, if it fits); a configuration is never cut."""
    at = exp_mod.with_options(exp_mod.get_scale(scale), start_pool=0)
    one = dataclasses.replace(experiment, configs=experiment.configs[:1])
    runs = max(stage_runs(one, at).values())
    chunks: list[list[int]] = [[]]
    for i, config in enumerate(experiment.configs):
        trial = dataclasses.replace(experiment, configs=tuple(experiment.configs[j] for j in chunks[-1] + [i]))
        if chunks[-1] and runs * len(chunks[-1] + [i]) * state_bytes(static_for(trial, at, task)) > STATE_BUDGET:
            chunks.append([])
        chunks[-1].append(i)
    return [()] if len(chunks) == 1 else [tuple(c) for c in chunks]


def jobs() -> list[Job]:
    """Every job the claims need, in campaign order: the first two tasks before the others; within each,
    `fast` jobs before one-env ones, and among those the most claims first; each experiment on a task in as
    few parts as its state allows (`parts`)."""
    needed: dict[tuple[str, str], set[str]] = {}
    for claim, (scale, experiments) in CLAIMS.items():
        for name in experiments:
            needed.setdefault((scale, name), set()).add(claim)
    ordered = []
    for first in (True, False):
        for (scale, name), claims in sorted(needed.items(), key=lambda kv: (kv[0][0] != "fast", -len(kv[1]),
                                                                                min(map(int, kv[1])))):  # fmt: skip
            experiment = exp_mod.load_experiment(name)
            for task in sorted(experiment.tasks, key=lambda t: FIRST_TASKS.index(t) if t in FIRST_TASKS else 9):
                if (task in FIRST_TASKS) == first:
                    for configs in parts(scale, experiment, task):
                        ordered.append(Job(scale, name, task, tuple(sorted(claims, key=int)), configs))
    return ordered


def stage_runs(experiment: exp_mod.Experiment, scale: exp_mod.Scale) -> dict[str, int]:
    """Runs per program of one task, as `plan.plan_stage` makes them: configurations x flips x learning-rate
    pairs x search seeds (the search), x final seeds (the final stage)."""
    cells = len(experiment.configs) * len(experiment.flips)
    return {"search": cells * len(scale.lr_grid) * scale.search_seeds, "final": cells * scale.seeds}


def _stage_runs(job: Job) -> dict[str, tuple[int, int, int, int, int]]:
    """Per stage: runs, iterations, sequential env steps per iteration, N_max and h_max of its program."""
    experiment = job.experiment_part()
    scale = exp_mod.get_scale(job.scale)
    static = static_for(experiment, scale, job.task)
    return {stage: (runs, static.num_iterations, static.rollout_length, static.n_max, static.h_max)
            for stage, runs in stage_runs(experiment, scale).items()}  # fmt: skip


# Tasks without a measurement borrow the nearest measured one's rates (the same solver, or the same body).
PROXY = {"hopper": "halfcheetah", "walker2d": "halfcheetah", "humanoidstandup": "humanoid"}


def interpolate(points: Sequence[tuple[float, float]], x: float) -> float:
    """Piecewise-linear through the measured (size, seconds), flat below the least size.

    Past the largest size it continues the last segment's slope, but never downwards: a larger batch does
    not take less time (a falling slope is measurement noise).
    """
    r, y = map(np.asarray, zip(*sorted(points)))
    if len(r) > 1 and x > r[-1]:
        return float(y[-1] + max(0.0, (y[-1] - y[-2]) / (r[-1] - r[-2])) * (x - r[-1]))
    return float(np.interp(x, r, y))


def stage_seconds(rates: dict, task: str, runs: int, n_max: int, scale: exp_mod.Scale) -> float | None:
    """One stage's program run alone: iterations x (rollout length x step + learn), the step interpolated at the
    envs stepped at once (runs x envs per run x (1 + N_max), TD-Ex's successors being a batch of their own)
    and learning at the runs.  `rates[task]` holds ("step" | "learn") -> [(size, seconds)]; a task without
    rates uses its `PROXY`'s; None if neither has any."""
    measured = task if task in rates else PROXY.get(task)
    if measured not in rates:
        return None
    step = interpolate(rates[measured]["step"], runs * scale.num_envs * (1 + n_max))
    learn = interpolate(rates[measured]["learn"], runs)
    iterations = scale.total_steps // (scale.rollout_length * scale.num_envs)
    return iterations * (scale.rollout_length * step + learn)


def read_costs(root: Path) -> pd.DataFrame:
    """The measured costs the estimates use (`COSTS`): per task and implementation, ms per env step of the
    rollout and ms of learning per iteration at a number of runs, with the device, date and source."""
    path = Path(root) / COSTS
    return pd.read_csv(path) if path.is_file() else pd.DataFrame(columns=["task", "impl", "runs", "rollout_ms",
                                                                           "learn_ms"])  # fmt: skip


def cost_rates(costs: pd.DataFrame, impl: str) -> dict:
    """`stage_seconds`' rates from the `costs` rows of one implementation (tasks measured at two or more sizes:
    one size gives no slope, and a 1,080-run program would be priced as the measured size)."""
    rates = {}
    for task, rows in costs[costs.impl == impl].groupby("task"):
        if rows.runs.nunique() >= 2:
            rates[task] = {"step": list(zip(rows.runs, rows.rollout_ms / 1e3)),
                           "learn": list(zip(rows.runs, rows.learn_ms / 1e3))}  # fmt: skip
    return rates


def mark_programs(sweep_dir: Path, programs: int) -> None:
    """Marks every call record of `sweep_dir`'s stages not yet marked (finished stages' timings and unfinished
    ones' `calls.json`) with `programs`: how many programs shared the device in the call that just ended.  The
    device script marks each job's records once its call ends, so every record tells its own call's share."""
    sweep_dir = Path(sweep_dir)
    for path in [*sweep_dir.glob("stages/*.json"), *sweep_dir.glob("checkpoints/*/calls.json")]:
        record = json.loads(path.read_text())
        unmarked = [call for call in record.get("calls", []) if "programs" not in call]
        for call in unmarked:
            call["programs"] = programs
        if unmarked:
            results.atomic_write_json(path, record)


def gpu_seconds(timing: dict) -> float:
    """A stage's share of the device: each call's compile and run time over the programs that shared the device
    in it (`mark_programs`; a call without that record counts whole), summed over the calls."""
    calls = timing.get("calls") or [{"compile_s": timing.get("total_compile_s", timing.get("compile_s", 0.0)),
                                      "run_s": timing.get("total_run_s", timing.get("run_s", 0.0))}]  # fmt: skip
    return sum((call["compile_s"] + call["run_s"]) / call.get("programs", 1) for call in calls)


def job_state(root: Path, job: Job) -> dict:
    """What is committed of `job` under `root`: each stage done or not, its measured times and commit, and
    whether an unfinished stage's state waits in `IN_FLIGHT`."""
    where = Path(root) / job.path
    state = {"done": (where / "results.csv.gz").is_file(),
             "in_flight": (Path(root) / IN_FLIGHT / f"{job.name}.tar.xz.aa").is_file()}
    for stage in STAGES:
        timing = where / "stages" / f"{job.task}-{stage}.json"
        state[stage] = json.loads(timing.read_text()) if timing.is_file() else None
    return state


def whole_paper(scale: str) -> list[Job]:
    """Every figure of the paper on every task at one scale (those `COVERED` by another's runs left out)."""
    claims = {name: tuple(c for c, (_, names) in CLAIMS.items() if name in names) for name in exp_mod.paper_experiments()}
    return [Job(scale, name, task, claims[name]) for name in exp_mod.paper_experiments() if name not in COVERED
            for task in exp_mod.load_experiment(name).tasks]  # fmt: skip


def plan_table(root: Path, planned: Sequence[Job] | None = None) -> pd.DataFrame:
    """The campaign (or the jobs `planned`) as a table: one row per (job, stage), in order, with runs,
    estimated and measured GPU minutes, and the state derived from `root` (to do, done with its commit)."""
    costs = read_costs(root)
    rates = {impl: cost_rates(costs, impl) for impl in ("jax", "warp")}
    rows = []
    for order, job in enumerate(jobs() if planned is None else planned, 1):
        state = job_state(root, job)
        scale = exp_mod.get_scale(job.scale)
        for stage, (runs, iterations, steps, n_max, h_max) in _stage_runs(job).items():
            est = stage_seconds(rates[job.impl], job.task, runs, n_max, scale)
            timing = state[stage]
            measured = None if timing is None else gpu_seconds(timing) / 60
            rows.append(dict(
                order=order, scale=job.scale, experiment=job.experiment, task=job.task,
                part=",".join(map(str, job.configs)) or "all", claims=",".join(job.claims), stage=stage, runs=runs, iterations=iterations, impl=job.impl,
                est_gpu_min=None if est is None else round(est / 60 + 1.5, 1),  # + a compile
                measured_gpu_min=None if measured is None else round(measured, 1),
                state=("done" if timing else "to do"), in_flight=state["in_flight"], commit=(timing or {}).get("commit", ""),
            ))  # fmt: skip
    return pd.DataFrame(rows)


def projection(table: pd.DataFrame) -> pd.DataFrame:
    """GPU-hours per scale: done, left, and the whole (measured where done, estimated elsewhere); stages
    without an estimate (no cost row for their task and implementation) are counted in `unestimated`."""
    minutes = table.measured_gpu_min.where(table.state == "done", table.est_gpu_min).astype(float)
    frame = table.assign(minutes=minutes, left=minutes.where(table.state != "done", 0.0))
    out = frame.groupby("scale", sort=False).agg(stages=("stage", "size"), done=("state", lambda s: (s == "done").sum()),
                                                 unestimated=("minutes", lambda m: int(m.isna().sum())),
                                                 gpu_hours=("minutes", "sum"), left_hours=("left", "sum"))  # fmt: skip
    out[["gpu_hours", "left_hours"]] = (out[["gpu_hours", "left_hours"]] / 60).round(1)
    return out.reset_index()


def pending(root: Path) -> list[Job]:
    """Jobs not done, in campaign order."""
    return [job for job in jobs() if not job_state(root, job)["done"]]


def next_jobs(root: Path, count: int, *, in_flight: Iterable[str] = (), warp: bool = True) -> list[Job]:
    """The `count` jobs a GPU call runs next: those in flight (named; their state is on the machine or came
    with the call) first, then the pending ones in campaign order; without `warp` installed none on warp, and
    with it one at most (two warp programs beside a JAX one crashed the GPU's context: BENCHMARKS.md)."""
    todo = [job for job in pending(root) if warp or job.impl != "warp"]
    named = [job_named(n) for n in in_flight]
    ordered = [job for job in named if job in todo] + [job for job in todo if job not in named]
    chosen: list[Job] = []
    for job in ordered:
        if len(chosen) < count and (job.impl != "warp" or all(j.impl != "warp" for j in chosen)):
            chosen.append(job)
    return chosen


def job_table(table: pd.DataFrame) -> pd.DataFrame:
    """`plan_table` one row per job: its stages' states and minutes side by side."""
    rows = []
    for (order, scale, experiment, task, part), group in table.groupby(["order", "scale", "experiment", "task", "part"],
                                                                     sort=False):  # fmt: skip
        by = group.set_index("stage")
        state = "done" if (by.state == "done").all() else ("search done" if by.state.get("search") == "done"
                                                             else "to do")  # fmt: skip
        if state != "done" and by.in_flight.any():
            state += ", in flight"  # its checkpoint is in IN_FLIGHT: the next call resumes it
        rows.append(dict(order=order, scale=scale, experiment=experiment, task=task, part=part, claims=by.claims.iloc[0],
                         impl=by.impl.iloc[0], runs="/".join(str(r) for r in by.runs),
                         est_gpu_min=by.est_gpu_min.sum(min_count=1), measured_gpu_min=by.measured_gpu_min.sum(min_count=1),
                         state=state, commit=",".join(c for c in dict.fromkeys(by.commit) if c)))  # fmt: skip
    return pd.DataFrame(rows)


def restore_sweep(root: Path, job: Job, out: Path) -> bool:
    """Rebuilds `job`'s sweep directory in `out` from what is committed (its identity and finished stages) so
    that `--resume` continues it; False if nothing of it is committed (start it without `--resume`)."""
    where = Path(root) / job.path
    if not (where / "sweep.json").is_file():
        return False
    (out / "stages").mkdir(parents=True, exist_ok=True)
    shutil.copy2(where / "sweep.json", out / "sweep.json")
    for table in sorted((where / "stages").glob("*.csv.gz")):
        with gzip.open(table, "rb") as source:
            results.atomic_write_bytes(out / "stages" / table.name[: -len(".gz")], source.read())
        shutil.copy2(table.with_name(table.name[: -len(".csv.gz")] + ".json"), out / "stages")
    return True


def ingest(root: Path, job: Job, sweep_dir: Path, *, commit: str) -> list[str]:
    """Commits what `sweep_dir` (the job's sweep brought back) has finished into `root`/job: each finished
    stage's table (thinned) and timing with `commit`, the identity, and once both stages are done the
    compacted results.  Returns what it wrote (stages newly finished, "results")."""
    sweep_dir, where = Path(sweep_dir), Path(root) / job.path
    marker = json.loads((sweep_dir / "sweep.json").read_text())
    subset = list(job.experiment_part().subset) if job.configs else []
    if (marker.get("experiment"), marker.get("scale"), marker.get("tasks"), marker.get("configs", {}).get(job.experiment, [])) \
            != (job.experiment, job.scale, [job.task], subset):  # fmt: skip
        raise ValueError(f"{sweep_dir} holds the sweep {marker.get('experiment')} at {marker.get('scale')} on "
                         f"{marker.get('tasks')} ({marker.get('configs', 'every configuration')}), not the job "
                         f"{job.name}")  # fmt: skip
    written = []
    results.atomic_write_json(where / "sweep.json", marker)
    for stage in STAGES:
        table, timing = (sweep_dir / "stages" / f"{job.task}-{stage}.{x}" for x in ("csv", "json"))
        if not table.is_file() or (where / "stages" / f"{table.name}.gz").is_file():
            continue
        thinned = results.thin_iterations(pd.read_csv(table), THINNED_POINTS)
        results.atomic_write_table(where / "stages" / f"{table.name}.gz", thinned)
        results.atomic_write_json(where / "stages" / timing.name, {**json.loads(timing.read_text()), "commit": commit})
        written.append(stage)
    if results.result_table_path(sweep_dir) is not None and not (where / "results.csv.gz").is_file():
        staging = where.parent / f".{job.task}-results"
        shutil.rmtree(staging, ignore_errors=True)
        results.compact_results(sweep_dir, staging, points=THINNED_POINTS)
        for name in ("config.json", "chosen_lr.csv", "results.csv.gz"):
            (staging / name).replace(where / name)
        shutil.rmtree(staging, ignore_errors=True)
        written.append("results")
    return written


def job_named(name: str, candidates: Iterable[Job] | None = None) -> Job:
    """The job of that `name` (`Job.name`)."""
    for job in candidates or jobs():
        if job.name == name:
            return job
    raise ValueError(f"unknown campaign job {name!r}; e.g. {', '.join(j.name for j in jobs()[:3])}")
