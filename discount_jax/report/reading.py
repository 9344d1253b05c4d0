"""Reading results: every results directory's runs, one row per run of either stage, with the protocol it ran
under and the task score ranges the margins are declared from.

A results directory is any results table (`results.RESULT_TABLES`) with a
`config.json` beside it (`sweep all`'s `OUT/NAME/` and a single sweep's
`OUT/` alike).  A run is named by its configuration's hyper-parameter columns
(`IDENTITY`), never by labels or experiment names, so a user's own experiment
counts and a run several experiments share counts once.

Per run, two measures of each scenario (SPEC §5, §6):

- final: the mean of the last 100 training episodes at the run's last iteration (`selection_return`,
  undiscounted, in scenario 1; `selection_discounted_return` in scenario 2), the learning-rate criterion;
- area: the mean over the run's iterations of its 10-episode curve (`episode_return`,
  `episode_discounted_return`), the area under the curve divided by its length.

A run's protocol is what its `config.json` records of the sweep's identity
(`Protocol`): runs of different protocols are never compared with each other.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from discount_jax import config as cfg
from discount_jax import envs, experiment as exp_mod, results
from discount_jax.variants import FHTD_ALL_HEADS, VARIANTS

UNDISCOUNTED, DISCOUNTED = exp_mod.SELECTION_METRICS  # a scenario is named by its selection column


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The columns of one scenario's measures: its selection column (the final measure) and its curve."""

    name: str
    final: str
    curve: str
    claims: str


SCENARIOS = {
    UNDISCOUNTED: Scenario("undiscounted", UNDISCOUNTED, "episode_return", "1–7"),
    DISCOUNTED: Scenario("discounted", DISCOUNTED, "episode_discounted_return", "9–10"),
}
MEASURES = ("final", "area")
MEASURE_TEXT = {
    "final": "the mean of the last 100 training episodes at the last iteration (the learning-rate criterion)",
    "area": "the area under the 10-episode curve: its mean over the run's iterations",
}

# Hyper-parameter columns that name a configuration (every declared one a sweep does not search), and the value each
# takes where a table lacks it (its declared default; those of None, the gammas, the flip and the weighting, are
# resolved below).
NAMING = tuple(k for k in cfg.KNOBS if not k.searched)
IDENTITY = ("algorithm", *(k.name for k in NAMING))
FLOAT_DEFAULTS = {k.name: k.default for k in NAMING if k.kind is float and k.default is not None}
INT_DEFAULTS = {k.name: k.default for k in NAMING if k.kind is int and k.default is not None}
NO_FLIP = -1  # flip_t0 of a run without a flip, in the report's tables
DEFAULT_BRANCH = cfg.HPARAM_DEFAULTS["td_ex_branch"]
RUN_KEYS = ("stage", "task", "config", "flip", "seed", "lr_actor", "critic_lr_ratio")
TABLE_COLUMNS = ("task", "stage", "seed", "algorithm", "gamma_critic", "env_steps", "lr_actor", "critic_lr_ratio",
                 UNDISCOUNTED, DISCOUNTED)  # fmt: skip
CURVES = tuple(s.curve for s in SCENARIOS.values())
KEPT_COLUMNS = {*TABLE_COLUMNS, *IDENTITY, *CURVES, "config", "flip", "iteration", "diverged", "experiment"}

# The paper's protocol (SPEC §3, §6), against which every result's protocol is compared.
PAPER_STEPS = exp_mod.PAPER_STEPS
PAPER_SEEDS = 30
PAPER_SEARCH = (len(exp_mod.PAPER_LR_GRID), 3)  # (alpha_A, beta) pairs, seeds per pair
PAPER_MRP_TRIALS = 10_000
PAPER_TRAINER = {"num_envs": 1, "rollout_length": 2048, "epochs": 10, "num_minibatches": 32}
# Recorded scale values that say how much was run or how it was scheduled, not what a run computes: the
# search and seed counts are compared per claim, the rest change no value.
NOT_DEFINITION = {"seeds", "search_seeds", "lr_grid", "chunk_iterations", "checkpoint_every", "mjx_linesearch_chunk",
                  "start_pool", "warp_worlds"}  # fmt: skip


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


@dataclasses.dataclass(frozen=True)
class Protocol:
    """What a sweep's `config.json` records of how its runs were computed: the scale's name, the steps per run,
    the trainer's loop sizes and the env's settings (`definition`), the start scheme and the identity's format.

    Two runs are compared only under one protocol (`key`).  None where config.json records no scale values.
    """

    scale: str
    definition: tuple[tuple[str, Any], ...] | None
    env_starts: str | None = None
    format: int | None = None

    @classmethod
    def of(cls, config: dict) -> "Protocol":
        values = config.get("scale_values")
        scale = str(config.get("scale", "?"))
        if not isinstance(values, dict):
            return cls(scale, None, config.get("env_starts"), config.get("format"))
        kept = {k: _jsonable(v) for k, v in values.items() if k not in NOT_DEFINITION}
        return cls(scale, tuple(sorted(kept.items())), config.get("env_starts"), config.get("format"))

    @property
    def key(self) -> str:
        return json.dumps([self.definition, self.env_starts, self.format], default=str)

    def value(self, name: str) -> Any:
        return dict(self.definition or ()).get(name)

    @property
    def num_envs(self) -> int | None:
        return self.value("num_envs")

    @property
    def total_steps(self) -> int | None:
        return self.value("total_steps")

    @property
    def one_env(self) -> bool:
        """The paper's collection: one env per run for the whole 2,048-step rollout."""
        return self.num_envs == 1 and self.value("rollout_length") == PAPER_TRAINER["rollout_length"]

    def env_differences(self) -> list[str]:
        """The recorded env settings that differ from the paper's setup (`envs.EnvConfig()`'s defaults)."""
        defaults = _jsonable(envs.EnvConfig().values())
        trainer = {f.name for f in dataclasses.fields(exp_mod.Scale)}
        out = []
        for name, value in self.definition or ():
            if name not in trainer and name in defaults and value != defaults[name]:
                out.append(f"{name}={value} (the paper's setup: {defaults[name]})")
            elif name not in trainer and name not in defaults:
                out.append(f"{name}={value} (a setting this version does not know)")
        return out

    def differences(self) -> list[str]:
        """How this protocol differs from the paper's, each a phrase (empty: it is the paper's)."""
        if self.definition is None:
            return ["protocol not recorded (config.json has no scale_values)"]
        out = []
        envs_per_run, rollout = self.num_envs, self.value("rollout_length")
        if envs_per_run != PAPER_TRAINER["num_envs"] or rollout != PAPER_TRAINER["rollout_length"]:
            out.append(f"{envs_per_run} envs per run × {rollout} steps per iteration (the paper: 1 × 2,048)")
        for name in ("epochs", "num_minibatches"):
            if self.value(name) != PAPER_TRAINER[name]:
                out.append(f"{name}={self.value(name)} (the paper: {PAPER_TRAINER[name]})")
        steps = self.total_steps
        if steps != PAPER_STEPS:
            out.append(f"{steps:,} steps per run (the paper: {PAPER_STEPS:,})" if isinstance(steps, int)
                       else f"steps per run {steps!r} (the paper: {PAPER_STEPS:,})")  # fmt: skip
        return out + self.env_differences()

    @property
    def label(self) -> str:
        """The scale's name and how it differs from the paper's protocol, in one line."""
        diffs = self.differences()
        return f"{self.scale}: {'; '.join(diffs)}" if diffs else f"{self.scale}: the paper's protocol"


@dataclasses.dataclass(frozen=True)
class Source:
    """One results directory: its final-stage rows (for the figures), `config.json`, `chosen_lr.csv` (or
    None), its runs (`run_table`), its protocol, its name in the report and, where it gives no runs, why."""

    name: str
    path: Path
    config: dict
    table: pd.DataFrame
    chosen: pd.DataFrame | None
    runs: pd.DataFrame | None
    protocol: Protocol
    skipped: str | None = None


def find_result_dirs(root: Path) -> list[Path]:
    """Directories under `root` (itself included) holding a results table (`results.RESULT_TABLES`) and `config.json`."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"results directory {root} does not exist or is not a directory")
    found = {p.parent for pattern in results.RESULT_TABLES for p in root.rglob(pattern)}
    return sorted(d for d in found if (d / "config.json").is_file())


def find_mrp_dirs(root: Path) -> list[Path]:
    """Directories under `root` holding the MRP experiment's `mrp.csv` and `config.json`."""
    return sorted(p.parent for p in Path(root).rglob("mrp.csv") if (p.parent / "config.json").is_file())


def load_source(path: Path, root: Path) -> Source:
    """A results directory's runs, named by its path relative to `root` (or by `root`'s name).

    Only the final stage's rows stay in memory beside the run table: a paper-scale
    sweep's search rows are as many again.
    """
    config = json.loads((path / "config.json").read_text())
    relative = path.resolve().relative_to(Path(root).resolve()).as_posix()
    name = relative if relative != "." else (path.resolve().name or str(path))
    metric = config.get("metric")
    wanted = KEPT_COLUMNS | ({metric} if isinstance(metric, str) else set())
    table = results.read_result_table(path, lambda c: c in wanted)
    chosen = pd.read_csv(path / "chosen_lr.csv") if (path / "chosen_lr.csv").is_file() else None
    protocol = Protocol.of(config)
    selection = config.get("selection")
    if "stage" not in table.columns:
        reason = "its table has no 'stage' column (a `train` table, not a sweep: no learning-rate search)"
    elif not (table["stage"].astype(str) == "final").any():
        reason = "it has no final-stage rows"
    elif selection not in SCENARIOS:
        reason = f"its config.json's 'selection' is {selection!r}, not {UNDISCOUNTED} or {DISCOUNTED}"
    else:
        reason = None
    if reason:
        return Source(name, path, config, table.iloc[:0], chosen, None, protocol, reason)
    missing = [c for c in TABLE_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"results table of {path} lacks the columns {missing}")
    runs = run_table(table, name, config, protocol)
    final = table[table["stage"].astype(str) == "final"].reset_index(drop=True)
    return Source(name, path, config, final, chosen, runs, protocol)


def _rounded(values: pd.Series) -> pd.Series:
    """Floats rounded to 6 decimals, so that float32 values from a table compare equal to Python literals."""
    return pd.to_numeric(values, errors="raise").astype(float).round(6)


def as_bool(series: pd.Series) -> pd.Series:
    """Bool columns that came back from CSV as strings or 0/1 become bool."""
    if series.dtype == bool:
        return series
    mapping = {"true": True, "false": False, "1": True, "0": False, "": False, "nan": False, "none": False}
    return series.map(lambda v: mapping.get(str(v).strip().lower(), bool(v))).astype(bool)


def identity_columns(rows: pd.DataFrame) -> pd.DataFrame:
    """The configuration columns of runs, with defaults where a column is missing.

    Values an algorithm's row of `VARIANTS` does not read are set to their defaults
    so they do not split a configuration: H and the parameterisation outside the
    FHTD critic target (and the parameterisation at H = 1024, where both train
    every head), N and the branching outside rows that take extra transitions
    (and the branching at N = 0, where there are no successors).
    """
    out = pd.DataFrame(index=rows.index)
    out["algorithm"] = rows["algorithm"].astype(str)
    unknown = sorted(set(out["algorithm"]) - set(VARIANTS))
    if unknown:
        raise ValueError(f"unknown algorithm {unknown[0]!r} in a results table; allowed: {', '.join(VARIANTS)}")
    row = out["algorithm"].map(VARIANTS)
    out["gamma_critic"] = _rounded(rows["gamma_critic"])
    out["gamma"] = _rounded(rows["gamma"]) if "gamma" in rows else out["gamma_critic"]
    for name, default in FLOAT_DEFAULTS.items():
        out[name] = _rounded(rows[name]) if name in rows else round(default, 6)
    for name, default in INT_DEFAULTS.items():
        out[name] = pd.to_numeric(rows[name]).fillna(default).astype(int) if name in rows else default
    t0 = pd.to_numeric(rows["flip_t0"], errors="coerce") if "flip_t0" in rows else pd.Series(np.nan, index=rows.index)
    out["flip_t0"] = t0.where(t0 < envs.NO_FLIP, NO_FLIP).fillna(NO_FLIP).astype(int)
    fhtd = row.map(lambda r: r.critic_target == "fhtd")
    out.loc[~fhtd, "horizon"], out.loc[~fhtd, "fhtd_param"] = INT_DEFAULTS["horizon"], INT_DEFAULTS["fhtd_param"]
    out.loc[fhtd & (out["horizon"] >= FHTD_ALL_HEADS), "fhtd_param"] = 2
    extra = row.map(lambda r: r.extra_transitions)
    out.loc[~extra, "n_extra"] = INT_DEFAULTS["n_extra"]
    branch = rows["td_ex_branch"] if "td_ex_branch" in rows else pd.Series(DEFAULT_BRANCH, index=rows.index)
    out["td_ex_branch"] = branch.fillna(DEFAULT_BRANCH).astype(str).where(extra & (out["n_extra"] > 0), DEFAULT_BRANCH)
    defaults = row.map(lambda r: r.actor_weighting)
    weighting = rows["actor_weighting"] if "actor_weighting" in rows else pd.Series(np.nan, index=rows.index)
    out["actor_weighting"] = weighting.where(weighting.notna() & (weighting.astype(str) != ""), defaults).astype(str)
    return out[list(IDENTITY)]


def identity_keys(identity: pd.DataFrame) -> pd.Series:
    """One string per row naming its configuration in scenario 1: every identity column but `gamma`, which
    changes no learning there (only the discounted metric).  Scenario 2 matches `gamma` beside it."""
    columns = [identity[c].astype(str) for c in IDENTITY if c != "gamma"]
    return functools.reduce(lambda joined, column: joined + "|" + column, columns)


def run_table(table: pd.DataFrame, source: str, config: dict, protocol: Protocol) -> pd.DataFrame:
    """One row per run of either stage: task, flip, configuration columns and key, learning rates, seed,
    steps, each scenario's final and area measures and its curve's lowest and highest value, the
    `diverged` flag at the last iteration, and where the run came from.
    """
    order = "iteration" if "iteration" in table else "env_steps"
    keys = [k for k in RUN_KEYS if k in table]
    table = table.sort_values(order, kind="stable")
    groups = table.groupby(keys, sort=False, dropna=False)
    last = groups.tail(1).set_index(keys)
    runs = identity_columns(last.reset_index()).set_index(last.index)
    runs["identity"] = identity_keys(runs)
    for scenario in SCENARIOS.values():
        runs[f"final_{scenario.name}"] = pd.to_numeric(last[scenario.final], errors="coerce").astype(float)
        if scenario.curve in table:
            curve = pd.to_numeric(table[scenario.curve], errors="coerce").astype(float)
            curve = curve.where(np.isfinite(curve))
            by_run = curve.groupby([table[k] for k in keys], sort=False, dropna=False)
            runs[f"area_{scenario.name}"] = by_run.mean().reindex(last.index)
            runs[f"curve_min_{scenario.name}"] = by_run.min().reindex(last.index)
            runs[f"curve_max_{scenario.name}"] = by_run.max().reindex(last.index)
        else:
            for prefix in ("area", "curve_min", "curve_max"):
                runs[f"{prefix}_{scenario.name}"] = math.nan
    runs["diverged"] = as_bool(last["diverged"]) if "diverged" in last else False
    runs["steps"] = pd.to_numeric(last["env_steps"]).astype(np.int64)
    runs = runs.reset_index()
    runs["stage"] = runs["stage"].astype(str)
    runs["task"] = runs["task"].astype(str)
    runs["flip"] = runs["flip_t0"] != NO_FLIP
    runs["config"] = runs["config"].astype(str) if "config" in runs else ""
    runs["lr_actor"], runs["critic_lr_ratio"] = _rounded(runs["lr_actor"]), _rounded(runs["critic_lr_ratio"])
    runs["seed"] = pd.to_numeric(runs["seed"]).astype(int)
    runs["selection"] = config["selection"]
    runs["experiment"] = str(config.get("experiment", source))
    runs["source"] = source
    runs["protocol"] = protocol.key
    return runs


def dedupe_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """Each run once: the same stage, protocol, configuration, selection, learning rates, seed and steps from
    several experiments."""
    key = ["stage", "protocol", "task", *IDENTITY, "selection", "lr_actor", "critic_lr_ratio", "seed", "steps"]
    return runs.drop_duplicates(subset=key, keep="first").reset_index(drop=True)


def empty_runs() -> pd.DataFrame:
    columns = ["stage", "task", "config", "flip", "seed", "lr_actor", "critic_lr_ratio", *IDENTITY, "identity",
               "diverged", "steps", "selection", "experiment", "source", "protocol"]  # fmt: skip
    columns += [f"{p}_{s.name}" for s in SCENARIOS.values() for p in ("final", "area", "curve_min", "curve_max")]
    return pd.DataFrame({c: pd.Series(dtype=object) for c in columns})


@dataclasses.dataclass(frozen=True)
class ScoreRange:
    """A task's fixed score references in one scenario: the lowest and highest score of any run in the
    results, and the margin δ = share × (high − low)."""

    task: str
    flip: bool
    scenario: str
    low: float
    high: float
    share: float
    runs: int

    @property
    def margin(self) -> float:
        return self.share * (self.high - self.low)

    @property
    def unit_name(self) -> str:
        return f"{self.task} (flipped)" if self.flip else self.task

    def normalised(self, values: np.ndarray) -> np.ndarray:
        """Scores mapped to [0, 1] by the references: 0 the lowest, 1 the highest."""
        span = self.high - self.low
        return np.zeros_like(values, float) if not span > 0 else (np.asarray(values, float) - self.low) / span


def score_ranges(runs: pd.DataFrame, share: float) -> dict[tuple[str, bool, str], ScoreRange]:
    """Per (task, flip, scenario): the lowest and highest score of the final-stage runs chosen by that scenario's
    measure, every configuration and protocol, diverged runs left out: any point of a run's 10-episode curve
    (its first is the untrained policy's) and its final measure.  The margin δ of every unit on that task is
    `share` of the span.  The search stage is left out: a learning rate it rejected can fall far below
    anything the paper compares."""
    out = {}
    for scenario_column, scenario in SCENARIOS.items():
        rows = runs[(runs["selection"] == scenario_column) & (runs["stage"] == "final")
                    & ~runs["diverged"].astype(bool)]  # fmt: skip
        for (task, flip), group in rows.groupby(["task", "flip"], sort=False):
            values = pd.concat([group[f"curve_min_{scenario.name}"], group[f"curve_max_{scenario.name}"],
                                group[f"final_{scenario.name}"]]).astype(float)  # fmt: skip
            values = values[np.isfinite(values)]
            if values.empty:
                continue
            out[(task, bool(flip), scenario_column)] = ScoreRange(task, bool(flip), scenario_column,
                                                                  float(values.min()), float(values.max()), share,
                                                                  len(group))  # fmt: skip
    return out


MRP_COLUMNS = ("alpha", "gamma", "nre_mean", "nre_std", "re_mean", "re_std", "trials")


def read_mrp(path: Path) -> pd.DataFrame:
    """`discount-jax mrp`'s table of mean and std of RE and NRE per (α, γ)."""
    if not (Path(path) / "mrp.csv").is_file():
        raise ValueError(f"no mrp.csv in {path}: give the output directory of `discount-jax mrp`")
    table = pd.read_csv(Path(path) / "mrp.csv")
    missing = [c for c in MRP_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{path}/mrp.csv lacks the columns {missing}; expected the output of `discount-jax mrp`")
    return table


def source_facts(source: Source) -> dict[str, Any]:
    """The scale a source ran at: its protocol, steps, seeds per configuration, search, device, versions."""
    runs = source.runs
    final = runs[runs["stage"] == "final"]
    values = source.config.get("scale_values") or {}
    lr_grid, per_config = values.get("lr_grid"), final.groupby(["task", "identity", "gamma"], dropna=False).size()
    device = source.config.get("device") or {}
    versions = source.config.get("versions") or {}
    return dict(
        source=source.name, experiment=str(source.config.get("experiment", "")), scale=source.protocol.scale,
        protocol=source.protocol.key, protocol_label=source.protocol.label,
        selection=source.config.get("selection"), steps=sorted(set(int(s) for s in final["steps"])),
        seeds=(int(per_config.min()), int(per_config.max())) if len(per_config) else (0, 0),
        num_envs=source.protocol.num_envs,
        search=(len(lr_grid) if lr_grid is not None else None, values.get("search_seeds")),
        search_runs=int((runs["stage"] == "search").sum()),
        device=f"{device.get('device_count', '?')}× {device.get('device_kind', '?')} ({device.get('platform', '?')})",
        versions=", ".join(f"{k} {versions[k]}" for k in ("discount-jax", "jax", "brax", "mujoco-mjx") if k in versions),
        final_runs=len(final), diverged=int(final["diverged"].sum()),
    )  # fmt: skip
