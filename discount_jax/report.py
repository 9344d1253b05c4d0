"""The paper's ten claims (SPEC §8) checked against sweep results: statistics, bootstrap intervals, verdicts.

`build_report(dirs)` reads every results directory under `dirs` (`sweep all`'s
`OUT/NAME/results.csv` and a single experiment's `OUT/results.csv` alike: any
`results.csv` with a `config.json` beside it) and, if given, the chain-MRP
results (`mrp.csv`); `write_report(report, out)` writes `REPORT.md`, two tidy
tables (`claims.csv`, `estimates.csv`) and the figures.

Configurations
    A claim compares configurations named by their hyper-parameter columns
    (`IDENTITY`: algorithm, γ_A, γ_C, γ, H, FHTD parameterisation, N, flip step,
    TD-Ex branching, actor weighting and the PPO constants), never by labels or
    experiment names: the runs of a user's own experiment count, and a run that
    several experiments share counts once.  A column a table lacks takes its
    default ("paper" branching, the algorithm's actor weighting).

The measure
    Per final-stage run, the mean over the last 100 training episodes at its
    last iteration, the paper's learning-rate criterion: `selection_return`
    (undiscounted) in scenario 1 (claims 1-7), `selection_discounted_return`
    in scenario 2 (claims 9-10).  A run counts for a scenario only if its
    experiment chose learning rates by that measure (`selection` in
    config.json): the learning rate is part of what a claim compares.

Diverged runs
    A run whose `diverged` flag is set at its last row, or whose measure is not
    finite, scores the lowest finite score of the runs that the comparison at
    hand puts side by side on that task (or (task, γ) pair): divergence counts
    against its configuration without making a mean infinite.  Every table
    counts such runs.

Intervals and verdicts
    A configuration's 95 % interval is the percentile bootstrap of its mean,
    seeds resampled within each (task, configuration).  "A lies above B" means
    A's interval lies wholly above B's; a configuration with one run has no
    interval, and any comparison with it is inconclusive.  A unit (a task, a
    (task, γ) pair, an MRP α) gets "holds", "does not hold", "inconclusive" or
    "no data"; a claim's verdict counts its units against a quota (`Quota`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from discount_jax import config as cfg
from discount_jax import envs, experiment as exp_mod, plots, results
from discount_jax.checks import check_int

HOLDS, FAILS, INCONCLUSIVE, NO_DATA = "holds", "does not hold", "inconclusive", "no data"
UNDISCOUNTED, DISCOUNTED = "selection_return", "selection_discounted_return"
MEASURES = {
    UNDISCOUNTED: "undiscounted return (original reward), mean of the last 100 training episodes at the last iteration",
    DISCOUNTED: "discounted return (original reward), mean of the last 100 training episodes at the last iteration",
}

# The paper's protocol (SPEC §6), against which every result's scale is compared.
PAPER_STEPS = exp_mod.PAPER_STEPS
PAPER_SEEDS = 30
PAPER_ENVS_PER_RUN = 1
PAPER_SEARCH = (len(exp_mod.PAPER_LR_GRID), 3)  # (alpha_A, beta) pairs, seeds per pair
PAPER_MRP_TRIALS = 10_000
PAPER_TASKS = exp_mod.ALL_TASKS

GAMMAS_CRITIC = (0.95, 0.97, 0.99, 0.995, 1.0)
EXTRA_TRANSITIONS = (0, 1, 2, 4)
HORIZONS = (16, 32, 64, 128, 256, 512)
DISCOUNTED_GAMMAS = exp_mod.DISCOUNTED_GAMMAS
LEVEL = 0.95
DEFAULT_REPS = 10_000

# Hyper-parameter columns that name a configuration, and the value each takes where a table lacks it.
IDENTITY = (
    "algorithm", "gamma_actor", "gamma_critic", "gamma", "horizon", "fhtd_param", "n_extra", "flip_t0",
    "td_ex_branch", "actor_weighting", "gae_lambda", "kl_threshold", "clip_epsilon",
)  # fmt: skip
FLOAT_DEFAULTS = {"gamma_actor": 1.0, "gae_lambda": 0.0, "kl_threshold": 1.5 * 0.01, "clip_epsilon": 0.2}
INT_DEFAULTS = {"horizon": 1, "fhtd_param": 1, "n_extra": 0}
NO_FLIP = -1
DEFAULT_BRANCH = "paper"
VERSION_KEYS = ("discount-jax", "jax", "brax", "mujoco-mjx")  # the versions a report names per source
TABLE_COLUMNS = ("task", "stage", "seed", "algorithm", "gamma_critic", "env_steps", "lr_actor", "critic_lr_ratio",
                 UNDISCOUNTED, DISCOUNTED)  # fmt: skip


# ---------------------------------------------------------------- reading results


@dataclasses.dataclass(frozen=True)
class Source:
    """One results directory: its final-stage rows, `config.json`, `chosen_lr.csv` (or None), its name in the
    report and, where it gives no final-stage runs, why (`skipped`)."""

    name: str
    path: Path
    config: dict
    table: pd.DataFrame
    chosen: pd.DataFrame | None
    skipped: str | None = None


def find_result_dirs(root: Path) -> list[Path]:
    """Directories under `root` (itself included) holding a results table (`results.RESULT_TABLES`) and `config.json`."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"results directory {root} does not exist or is not a directory")
    found = {p.parent for pattern in results.RESULT_TABLES for p in root.rglob(pattern)}
    dirs = [d for d in found if (d / "config.json").is_file()]
    return sorted(dirs)


def find_mrp_dirs(root: Path) -> list[Path]:
    """Directories under `root` holding the MRP experiment's `mrp.csv` and `config.json`."""
    return sorted(p.parent for p in Path(root).rglob("mrp.csv") if (p.parent / "config.json").is_file())


# Columns a source keeps beyond its metric: the claims' and the figures' (the rest of a table is not read).
KEPT_COLUMNS = {*TABLE_COLUMNS, *IDENTITY, "config", "flip", "iteration", "diverged", "experiment"}


def read_table(path: Path, metric: Any) -> pd.DataFrame:
    """The kept columns of a directory's results table (`results.read_result_table`)."""
    wanted = KEPT_COLUMNS | ({metric} if isinstance(metric, str) else set())
    return results.read_result_table(path, lambda c: c in wanted)


def load_source(path: Path, root: Path) -> Source:
    """A results directory's final-stage rows, named by its path relative to `root` (or by `root`'s name).

    Only the final stage's rows and the kept columns stay in memory: a paper-scale
    sweep's search rows are as many again.
    """
    config = json.loads((path / "config.json").read_text())
    relative = path.resolve().relative_to(Path(root).resolve()).as_posix()
    name = relative if relative != "." else (path.resolve().name or str(path))
    table = read_table(path, config.get("metric"))
    chosen_path = path / "chosen_lr.csv"
    chosen = pd.read_csv(chosen_path) if chosen_path.is_file() else None
    if "stage" not in table.columns:
        reason = "its table has no 'stage' column (a `train` table, not a sweep: no learning-rate search)"
        return Source(name, path, config, table.iloc[:0], chosen, reason)
    final = table[table["stage"].astype(str) == "final"].reset_index(drop=True)
    selection = config.get("selection")
    reason = ("it has no final-stage rows" if final.empty
              else None if selection in (UNDISCOUNTED, DISCOUNTED)
              else f"its config.json's 'selection' is {selection!r}, not {UNDISCOUNTED} or {DISCOUNTED}")  # fmt: skip
    return Source(name, path, config, final, chosen, reason)


def _rounded(values: pd.Series) -> pd.Series:
    """Floats rounded to 6 decimals, so that float32 values from a table compare equal to Python literals."""
    return pd.to_numeric(values, errors="raise").astype(float).round(6)


def identity_columns(last: pd.DataFrame) -> pd.DataFrame:
    """The configuration columns of a table's runs, with defaults where a column is missing.

    Values an algorithm ignores are set to their defaults so they do not split a
    configuration: the branching outside PPO-TD-Ex, H and the parameterisation
    outside PPO-FHTD, and for PPO-TD-Ex with N = 0 (no successors, the same run in either mode).
    """
    out = pd.DataFrame(index=last.index)
    out["algorithm"] = last["algorithm"].astype(str)
    unknown = sorted(set(out["algorithm"]) - set(cfg.ALGORITHMS))
    if unknown:
        raise ValueError(f"unknown algorithm {unknown[0]!r} in a results table; allowed: {', '.join(cfg.ALGORITHMS)}")
    out["gamma_critic"] = _rounded(last["gamma_critic"])
    out["gamma"] = _rounded(last["gamma"]) if "gamma" in last else out["gamma_critic"]
    for name, default in FLOAT_DEFAULTS.items():
        out[name] = _rounded(last[name]) if name in last else round(default, 6)
    for name, default in INT_DEFAULTS.items():
        out[name] = pd.to_numeric(last[name]).astype(int) if name in last else default
    out["flip_t0"] = pd.to_numeric(last["flip_t0"]).fillna(NO_FLIP).astype(int) if "flip_t0" in last else NO_FLIP
    fhtd = out["algorithm"] == "ppo_fhtd"
    out.loc[~fhtd, "horizon"], out.loc[~fhtd, "fhtd_param"] = INT_DEFAULTS["horizon"], INT_DEFAULTS["fhtd_param"]
    branch = last["td_ex_branch"] if "td_ex_branch" in last else pd.Series(DEFAULT_BRANCH, index=last.index)
    tdex = (out["algorithm"] == "ppo_td_ex") & (out["n_extra"] > 0)
    out["td_ex_branch"] = branch.fillna(DEFAULT_BRANCH).astype(str).where(tdex, DEFAULT_BRANCH)
    defaults = out["algorithm"].map(cfg.default_actor_weighting)
    weighting = last["actor_weighting"] if "actor_weighting" in last else pd.Series(np.nan, index=last.index)
    out["actor_weighting"] = weighting.where(weighting.notna() & (weighting.astype(str) != ""), defaults).astype(str)
    return out[list(IDENTITY)]


def final_runs(source: Source) -> pd.DataFrame:
    """One row per final-stage run of a source: task, configuration columns, learning rates, seed, steps, scores.

    A run is its last iteration; `diverged` is its flag there.  The source's
    name, experiment and `selection` travel with each run.
    """
    final = source.table  # `load_source` keeps the final stage only
    missing = [c for c in TABLE_COLUMNS if c not in final.columns]
    if missing:
        raise ValueError(f"results table of {source.path} lacks the columns {missing}")
    order = "iteration" if "iteration" in final else "env_steps"
    keys = [k for k in ("task", "config", "flip", "seed", "lr_actor", "critic_lr_ratio") if k in final]
    last = final.sort_values(order, kind="stable").groupby(keys, sort=False, dropna=False).tail(1)
    runs = identity_columns(last)
    runs.insert(0, "task", last["task"].astype(str))
    runs["flip"] = runs["flip_t0"] != NO_FLIP
    runs["config"] = last["config"].astype(str) if "config" in last else ""
    runs["lr_actor"], runs["critic_lr_ratio"] = _rounded(last["lr_actor"]), _rounded(last["critic_lr_ratio"])
    runs["seed"] = pd.to_numeric(last["seed"]).astype(int)
    runs["steps"] = pd.to_numeric(last["env_steps"]).astype(np.int64)
    for measure in (UNDISCOUNTED, DISCOUNTED):
        runs[measure] = pd.to_numeric(last[measure], errors="coerce").astype(float)
    runs["diverged"] = plots._as_bool(last["diverged"]) if "diverged" in last else False
    runs["selection"] = source.config["selection"]
    runs["experiment"] = str(source.config.get("experiment", source.name))
    runs["source"] = source.name
    return runs.reset_index(drop=True)


def dedupe_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """Each run once: the same configuration, selection, learning rates, seed and steps from several experiments."""
    key = ["task", *IDENTITY, "selection", "lr_actor", "critic_lr_ratio", "seed", "steps"]
    return runs.drop_duplicates(subset=key, keep="first").reset_index(drop=True)


def source_facts(source: Source, runs: pd.DataFrame) -> dict[str, Any]:
    """The scale a source ran at: steps, seeds per configuration, envs per run, search, physics, device, versions."""
    values = source.config.get("scale_values") or {}
    lr_grid, per_config = values.get("lr_grid"), runs.groupby(["task", *IDENTITY], dropna=False).size()
    search = (len(lr_grid) if lr_grid is not None else None, values.get("search_seeds"))
    solver, impl = values.get("mjx_solver"), values.get("mjx_impl", "jax")
    physics = f"MJX ({impl})" + (f", solver {solver[0]},{solver[1]}" if solver else "")
    physics += "" if values.get("clip_actions", True) else ", actions unclipped"
    device = source.config.get("device") or {}
    versions = source.config.get("versions") or {}
    return dict(
        source=source.name, experiment=str(source.config.get("experiment", "")), scale=source.config.get("scale", "?"),
        selection=source.config.get("selection"), steps=sorted(set(runs["steps"])),
        seeds=(int(per_config.min()), int(per_config.max())) if len(per_config) else (0, 0),
        num_envs=values.get("num_envs"), search=search,
        physics=physics, physics_default=impl == "jax" and not solver and values.get("clip_actions", True),
        device=f"{device.get('device_count', '?')}× {device.get('device_kind', '?')} ({device.get('platform', '?')})",
        versions=", ".join(f"{k} {versions[k]}" for k in VERSION_KEYS if k in versions),
        final_runs=len(runs), diverged=int(runs["diverged"].sum()),
    )  # fmt: skip


# ---------------------------------------------------------------- bootstrap and aggregates


def stratified_bootstrap(
    strata: Sequence[np.ndarray], statistic: Callable[[list[np.ndarray]], np.ndarray], *, reps: int,
    rng: np.random.Generator, level: float = LEVEL,
) -> tuple[float, float]:  # fmt: skip
    """Percentile interval of `statistic` over replicates that resample each stratum within itself.

    Each replicate draws, for every stratum of `n_i` values, `n_i` of them with
    replacement; no value moves between strata (rliable's stratified bootstrap).
    `statistic` maps the resampled strata, each `[reps, n_i]`, to `[reps]`.
    """
    check_int("reps", reps, minimum=1)
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    resampled = [np.asarray(s, float)[rng.integers(0, len(s), size=(reps, len(s)))] for s in strata]
    tail = (1 - level) / 2
    low, high = np.quantile(statistic(resampled), [tail, 1 - tail])
    return float(low), float(high)


def mean_interval(values: np.ndarray, *, reps: int, rng: np.random.Generator) -> tuple[float, float]:
    """The bootstrap interval of the mean of `values` (one stratum)."""
    return stratified_bootstrap([values], lambda xs: xs[0].mean(axis=-1), reps=reps, rng=rng)


def interquartile_mean(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The mean of the middle 50 % (25 % trimmed from each end), as rliable's IQM."""
    return stats.trim_mean(values, 0.25, axis=axis)


def probability_of_improvement(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> np.ndarray:
    """P(X > Y) averaged over tasks: per task `P(x > y) + P(x = y) / 2` over all pairs of runs.

    `xs[k]` and `ys[k]` are task k's runs (`[..., n]`, leading axes batched), so a
    task's value is the Mann-Whitney U statistic over `n_x n_y`, as rliable's.
    """
    per_task = []
    for x, y in zip(xs, ys):
        x, y = np.asarray(x, float)[..., :, None], np.asarray(y, float)[..., None, :]
        per_task.append((x > y).mean(axis=(-2, -1)) + 0.5 * (x == y).mean(axis=(-2, -1)))
    return np.mean(per_task, axis=0)


def min_max_normalised(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both samples mapped by one affine map to [0, 1]: 0 the lowest run of either, 1 the highest."""
    low, high = min(x.min(), y.min()), max(x.max(), y.max())
    span = high - low
    if span == 0:
        return np.zeros_like(x, float), np.zeros_like(y, float)
    return (x - low) / span, (y - low) / span


# ---------------------------------------------------------------- configurations and their estimates


@dataclasses.dataclass(frozen=True)
class Spec:
    """One configuration a claim compares: an algorithm and the hyper-parameter values it fixes.

    A value may be a tuple of allowed values.  Columns the spec does not fix
    must hold their defaults (`FLOAT_DEFAULTS`, `INT_DEFAULTS`, no flip,
    "paper" branching, the algorithm's actor weighting), except `gamma`, which
    changes no learning in scenario 1 (only the discounted metric).
    """

    label: str
    algorithm: str
    values: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def of(cls, label: str, algorithm: str, **values: Any) -> "Spec":
        return cls(label, algorithm, tuple(values.items()))

    def required(self) -> dict[str, Any]:
        wanted = {**FLOAT_DEFAULTS, **INT_DEFAULTS, "flip_t0": NO_FLIP, "td_ex_branch": DEFAULT_BRANCH,
                  "actor_weighting": cfg.default_actor_weighting(self.algorithm)}  # fmt: skip
        return {**wanted, **dict(self.values)}


def ppo_spec(gamma_critic: float) -> Spec:
    return Spec.of(f"PPO γ_C={gamma_critic:g}", "ppo", gamma_critic=gamma_critic)


def td_spec(gamma_critic: float) -> Spec:
    return Spec.of(f"PPO-TD γ_C={gamma_critic:g}", "ppo_td", gamma_critic=gamma_critic)


def td_ex_spec(gamma_critic: float, n_extra: int, branch: str = DEFAULT_BRANCH) -> Spec:
    """PPO-TD-Ex; with N = 0 there is no successor, so its run is the same (and named so) in either mode."""
    branch = branch if n_extra else DEFAULT_BRANCH
    suffix = "" if branch == DEFAULT_BRANCH else f" ({branch} branching)"
    return Spec.of(f"PPO-TD-Ex γ_C={gamma_critic:g} N={n_extra}{suffix}", "ppo_td_ex", gamma_critic=gamma_critic,
                   n_extra=n_extra, td_ex_branch=branch)  # fmt: skip


def fhtd_spec(horizon: int, fhtd_param: int) -> Spec:
    """PPO-FHTD; H = 1024 trains every head under either parameterisation, so both count as one model."""
    if horizon == 1024:
        return Spec.of("PPO-FHTD H=1024", "ppo_fhtd", horizon=1024, fhtd_param=(1, 2))
    return Spec.of(f"PPO-FHTD(p{fhtd_param}) H={horizon}", "ppo_fhtd", horizon=horizon, fhtd_param=fhtd_param)


def discounted_specs(gamma: float, flip: bool) -> dict[str, Spec]:
    """Scenario 2 at objective discount γ: PPO, DisPPO and AuxPPO with γ_C = γ, on the original or flipped task."""
    common = dict(gamma_critic=gamma, gamma=gamma, flip_t0=envs.flip_step(gamma) if flip else NO_FLIP)
    return {
        "PPO": Spec.of(f"PPO γ={gamma:g}", "ppo", **common),
        "DisPPO": Spec.of(f"DisPPO γ={gamma:g}", "dis_ppo", gamma_actor=gamma, **common),
        "AuxPPO": Spec.of(f"AuxPPO γ={gamma:g}", "aux_ppo", gamma_actor=gamma, **common),
    }


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A configuration's mean score on one unit with its 95 % interval (NaN with fewer than two runs)."""

    label: str
    mean: float
    low: float
    high: float
    n: int
    n_diverged: int = 0
    lr_actor: float = math.nan
    critic_lr_ratio: float = math.nan
    steps: int = 0
    sources: tuple[str, ...] = ()
    ignored: int = 0  # runs of the same configuration at other learning rates or scales, left out

    @property
    def has_interval(self) -> bool:
        return self.n >= 2 and math.isfinite(self.low) and math.isfinite(self.high)

    def text(self) -> str:
        diverged = f", {self.n_diverged} diverged" if self.n_diverged else ""
        return f"{self.label} {_num(self.mean)} [{_num(self.low)}, {_num(self.high)}] (n={self.n}{diverged})"


@dataclasses.dataclass(frozen=True)
class Sample:
    """The runs of one configuration on one task: scores (NaN where diverged) and where they came from."""

    spec: Spec
    scores: np.ndarray
    lr_actor: float
    critic_lr_ratio: float
    steps: int
    sources: tuple[str, ...]
    ignored: int


@dataclasses.dataclass
class Evidence:
    """Every source's final-stage runs, one row per run, and how a claim draws a configuration's estimate."""

    runs: pd.DataFrame
    facts: dict[str, dict]
    reps: int = DEFAULT_REPS
    seed: int = 0

    def tasks(self, measure: str, flip: bool = False) -> list[str]:
        """Tasks with runs selected by `measure` (on flipped tasks if `flip`), the paper's first, in its order."""
        rows = self.runs[(self.runs["selection"] == measure) & (self.runs["flip"] == flip)]
        present = list(dict.fromkeys(rows["task"]))
        return [t for t in PAPER_TASKS if t in present] + [t for t in present if t not in PAPER_TASKS]

    def matching(self, spec: Spec, measure: str, task: str | None = None) -> pd.DataFrame:
        """The runs of `spec`'s configuration chosen by `measure` (on `task`, or on any)."""
        runs = self.runs
        if runs.empty:
            return runs
        mask = (runs["algorithm"] == spec.algorithm) & (runs["selection"] == measure)
        if task is not None:
            mask &= runs["task"] == task
        for column, wanted in spec.required().items():
            allowed = wanted if isinstance(wanted, tuple) else (wanted,)
            if isinstance(allowed[0], str):
                mask &= runs[column].isin(allowed)
            else:
                mask &= np.logical_or.reduce([np.isclose(runs[column], a, rtol=0, atol=1e-6) for a in allowed])
        return runs[mask]

    def sample(self, task: str, spec: Spec, measure: str) -> Sample | None:
        """The runs of one variant of the configuration: at the largest steps, then the most seeds.

        A configuration may appear at several learning rates or scales (two
        separate sweeps); they are not pooled, and the others count as ignored.
        """
        rows = self.matching(spec, measure, task)
        if rows.empty:
            return None
        variant = [*IDENTITY, "lr_actor", "critic_lr_ratio", "steps"]
        sizes = rows.groupby(variant, dropna=False, sort=False).size().reset_index(name="n")
        best = sizes.sort_values(["steps", "n"], ascending=False, kind="stable").iloc[0]
        chosen = rows[np.logical_and.reduce([rows[c] == best[c] for c in variant])]
        scores = np.where(chosen["diverged"].to_numpy(bool), np.nan, chosen[measure].to_numpy(float))
        scores[~np.isfinite(scores)] = np.nan
        return Sample(spec, scores, float(best["lr_actor"]), float(best["critic_lr_ratio"]), int(best["steps"]),
                      tuple(dict.fromkeys(chosen["source"])), len(rows) - len(chosen))  # fmt: skip

    def estimates(self, task: str, specs: Sequence[Spec], measure: str) -> dict[str, Estimate]:
        """The estimates of those `specs` with runs on `task`, diverged runs scored as the worst finite score.

        Where every run compared diverged there is no finite score: the means are
        NaN, without intervals, and every comparison is inconclusive.
        """
        samples = [s for s in (self.sample(task, spec, measure) for spec in specs) if s is not None]
        finite = np.concatenate([s.scores[np.isfinite(s.scores)] for s in samples]) if samples else np.array([])
        worst = float(finite.min()) if finite.size else math.nan
        return {s.spec.label: self._estimate(task, s, worst, measure) for s in samples}

    def _estimate(self, task: str, sample: Sample, worst: float, measure: str) -> Estimate:
        scores = np.where(np.isnan(sample.scores), worst, sample.scores)
        # One generator per (task, configuration, measure): an interval does not depend on what else is computed.
        rng = np.random.default_rng([self.seed, zlib.crc32(f"{task}|{sample.spec.label}|{measure}".encode())])
        low, high = mean_interval(scores, reps=self.reps, rng=rng) if len(scores) >= 2 else (math.nan, math.nan)
        return Estimate(sample.spec.label, float(scores.mean()), low, high, len(scores),
                        int(np.isnan(sample.scores).sum()), sample.lr_actor, sample.critic_lr_ratio, sample.steps,
                        sample.sources, sample.ignored)  # fmt: skip

    def absent(self, specs: Sequence[Spec], measure: str) -> list[str]:
        """Labels of the `specs` without any run chosen by `measure` on any task."""
        return [s.label for s in specs if self.matching(s, measure).empty]


# ---------------------------------------------------------------- comparisons, units, quotas


def above(a: Estimate, b: Estimate) -> bool:
    """A's interval lies wholly above B's (False where either has no interval)."""
    return a.has_interval and b.has_interval and a.low > b.high


def beats(a: Estimate, b: Estimate) -> str:
    """Holds if A's interval lies above B's, does not hold if B's lies above A's, else inconclusive."""
    return HOLDS if above(a, b) else FAILS if above(b, a) else INCONCLUSIVE


def drops(a: Estimate, reference: Estimate) -> str:
    """A drops below the reference: holds if the reference's interval lies above A's; does not hold if A's
    mean reaches the reference's interval (A.mean >= its lower end); else inconclusive."""
    if not (a.has_interval and reference.has_interval):
        return INCONCLUSIVE
    return HOLDS if above(reference, a) else FAILS if a.mean >= reference.low else INCONCLUSIVE


def not_worse(a: Estimate, reference: Estimate) -> str:
    """The negation of `drops`: holds if A's mean reaches the reference's interval, does not hold if the
    reference's interval lies above A's."""
    return {HOLDS: FAILS, FAILS: HOLDS}.get(drops(a, reference), INCONCLUSIVE)


def close(a: Estimate, b: Estimate) -> str:
    """A ≈ B: holds if each mean lies in the other's interval, does not hold if the intervals are disjoint."""
    if not (a.has_interval and b.has_interval):
        return INCONCLUSIVE
    if above(a, b) or above(b, a):
        return FAILS
    inside = b.low <= a.mean <= b.high and a.low <= b.mean <= a.high
    return HOLDS if inside else INCONCLUSIVE


def all_of(verdicts: Sequence[str]) -> str:
    """A conjunction: does not hold if any does not hold, holds if all hold, else inconclusive."""
    if FAILS in verdicts:
        return FAILS
    return HOLDS if verdicts and all(v == HOLDS for v in verdicts) else INCONCLUSIVE


@dataclasses.dataclass(frozen=True)
class UnitResult:
    """One unit's verdict, what it compared, and the estimates it used."""

    unit: str
    verdict: str
    detail: str
    estimates: tuple[Estimate, ...] = ()


@dataclasses.dataclass(frozen=True)
class Quota:
    """How many of the units with data must hold: `share = (k, of)` is k of every `of`, rounded up; None is
    more than half."""

    text: str
    share: tuple[int, int] | None

    def required(self, n: int) -> int:
        if self.share is None:
            return n // 2 + 1
        k, of = self.share
        return -(-k * n // of)


EVERY = Quota("every {unit} with data", (1, 1))
MOST = Quota("more than half of the {unit}s with data", None)


def paper_count(k: int, of: int) -> Quota:
    """The paper's count, k of `of` units, scaled to the units with data and rounded up."""
    return Quota(f"at least the paper's {k} of {of} {{unit}}s, scaled to the {{unit}}s with data and rounded up",
                 (k, of))


@dataclasses.dataclass(frozen=True)
class PartResult:
    """One statement of a claim: the rule each unit follows, the quota, the units and the verdict."""

    statement: str
    rule: str
    quota: str
    units: tuple[UnitResult, ...]
    verdict: str
    summary: str


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    """A claim of SPEC §8: its parts, overall verdict, the measure and how its scale differs from the paper's."""

    number: int
    statement: str
    measure: str
    parts: tuple[PartResult, ...]
    verdict: str
    scale: tuple[str, ...]
    diverged: int


def count_verdict(units: Sequence[UnitResult], quota: Quota, unit: str) -> tuple[str, str]:
    """The verdict of units against a quota, and a sentence saying how it was reached.

    With n units with data and r = quota.required(n): holds if at least r hold;
    does not hold if fewer than r would hold even with every inconclusive unit
    counted as holding; inconclusive otherwise.
    """
    data = [u for u in units if u.verdict != NO_DATA]
    counts = {v: sum(u.verdict == v for u in data) for v in (HOLDS, INCONCLUSIVE, FAILS)}
    n, need = len(data), quota.required(len(data))
    verdict = HOLDS if counts[HOLDS] >= need else FAILS if counts[HOLDS] + counts[INCONCLUSIVE] < need else INCONCLUSIVE
    summary = (f"holds on {counts[HOLDS]} of {n} {unit}s with data ({counts[INCONCLUSIVE]} inconclusive, "
               f"{counts[FAILS]} do not hold; {len(units) - n} without data); needs {need}")  # fmt: skip
    return verdict, summary


def make_part(statement: str, rule: str, quota: Quota, units: Sequence[UnitResult], unit: str,
              missing: str) -> PartResult:  # fmt: skip
    """A part from its units; `missing` says what is lacking when no unit has data."""
    if not any(u.verdict != NO_DATA for u in units):
        return PartResult(statement, rule, quota.text.format(unit=unit), tuple(units), NO_DATA, missing)
    verdict, summary = count_verdict(units, quota, unit)
    return PartResult(statement, rule, quota.text.format(unit=unit), tuple(units), verdict, summary)


def combine(parts: Sequence[PartResult]) -> str:
    """A claim of several parts holds only if every part holds; a part without data makes it inconclusive."""
    verdicts = [p.verdict for p in parts]
    if all(v == NO_DATA for v in verdicts):
        return NO_DATA
    return all_of([INCONCLUSIVE if v == NO_DATA else v for v in verdicts])


def lacking(unit: str, estimates: dict[str, Estimate], required: Sequence[str],
            any_of: Sequence[str] = ()) -> UnitResult | None:  # fmt: skip
    """A no-data result naming what a unit lacks, or None when it has what the comparison needs."""
    missing = [label for label in required if label not in estimates]
    if any_of and not any(label in estimates for label in any_of):
        missing.append(" or ".join(any_of))
    if not missing:
        return None
    return UnitResult(unit, NO_DATA, "no final-stage runs of " + "; ".join(missing), tuple(estimates.values()))


def no_data_reason(ev: Evidence, specs: Sequence[Spec], measure: str, family: str, where: str = "on any task") -> str:
    """Why a part has no unit with data: the configurations without runs anywhere (all of them: `family`), or
    that no unit has all those it compares."""
    absent = ev.absent(specs, measure)
    chosen = f"(learning rates chosen by the {'undiscounted' if measure == UNDISCOUNTED else 'discounted'} return)"
    if len(absent) == len(specs):
        return f"no final-stage runs of {family} {where} {chosen}"
    if absent:
        return f"no final-stage runs of {'; '.join(absent)} {where} {chosen}"
    return f"no unit has runs of all the configurations compared ({', '.join(s.label for s in specs)})"


# ---------------------------------------------------------------- the claims


def _rank(estimate: Estimate) -> float:
    """An estimate's mean for picking the best, NaN (every run diverged) lowest."""
    return estimate.mean if math.isfinite(estimate.mean) else -math.inf


def best_against(estimates: dict[str, Estimate], reference: str, unit: str) -> UnitResult:
    """The best of the others (highest mean) against the reference: `beats(best, reference)`."""
    ref = estimates[reference]
    best = max((e for label, e in estimates.items() if label != reference), key=_rank)
    return UnitResult(unit, beats(best, ref), f"best other: {best.text()}; against {ref.text()}",
                      tuple(estimates.values()))  # fmt: skip


def _best_below_part(ev: Evidence, specs: Sequence[Spec], quota: Quota, statement: str, what: str,
                     family: str) -> PartResult:  # fmt: skip
    """Claims 1, 3 and 6: the best configuration other than the last spec lies above it."""
    reference, others = specs[-1].label, [s.label for s in specs[:-1]]
    units = []
    for task in ev.tasks(UNDISCOUNTED):
        estimates = ev.estimates(task, specs, UNDISCOUNTED)
        units.append(lacking(task, estimates, [reference], others) or best_against(estimates, reference, task))
    rule = (f"the {what} with the highest mean lies above {reference} (holds); {reference} lies above it (does not "
            "hold); the intervals overlap (inconclusive)")  # fmt: skip
    return make_part(statement, rule, quota, units, "task", no_data_reason(ev, specs, UNDISCOUNTED, family))


def claim_1(ev: Evidence) -> list[PartResult]:
    statement = "PPO: the best γ_C is below 1 on every task; γ_C = 1 usually drops"
    return [_best_below_part(ev, [ppo_spec(g) for g in GAMMAS_CRITIC], EVERY, statement, "γ_C < 1", "PPO (any γ_C)")]


def claim_2(ev: Evidence) -> list[PartResult]:
    statement = "PPO-TD γ_C = 1 beats PPO γ_C = 1 on four tasks"
    td, ppo = td_spec(1.0), ppo_spec(1.0)
    units = []
    for task in ev.tasks(UNDISCOUNTED):
        e = ev.estimates(task, [td, ppo], UNDISCOUNTED)
        units.append(lacking(task, e, [td.label, ppo.label]) or UnitResult(
            task, beats(e[td.label], e[ppo.label]), f"{e[td.label].text()}; {e[ppo.label].text()}", tuple(e.values())))
    rule = f"{td.label} lies above {ppo.label} (holds), below it (does not hold), the intervals overlap (inconclusive)"
    reason = no_data_reason(ev, [td, ppo], UNDISCOUNTED, f"{td.label} or {ppo.label}")
    return [make_part(statement, rule, paper_count(4, 6), units, "task", reason)]


def claim_3(ev: Evidence) -> list[PartResult]:
    statement = "PPO-TD still prefers γ_C < 1"
    specs = [td_spec(g) for g in GAMMAS_CRITIC]
    return [_best_below_part(ev, specs, MOST, statement, "γ_C < 1", "PPO-TD (any γ_C)")]


def _extra_units(ev: Evidence, gamma_critic: float, judge: Callable, branch: str = DEFAULT_BRANCH) -> list[UnitResult]:
    """TD-Ex at one γ_C: per task, `judge(N, N=0)` for every N >= 1 present, joined by `all_of`."""
    specs = [td_ex_spec(gamma_critic, n, branch) for n in EXTRA_TRANSITIONS]
    base, extra = specs[0].label, [s.label for s in specs[1:]]
    units = []
    for task in ev.tasks(UNDISCOUNTED):
        e = ev.estimates(task, specs, UNDISCOUNTED)
        missing = lacking(task, e, [base], extra)
        if missing:
            units.append(missing)
            continue
        verdicts = {label: judge(e[label], e[base]) for label in extra if label in e}
        detail = f"against {e[base].text()}: " + "; ".join(f"{e[k].text()} {v}" for k, v in verdicts.items())
        units.append(UnitResult(task, all_of(list(verdicts.values())), detail, tuple(e.values())))
    return units


def claim_4(ev: Evidence) -> list[PartResult]:
    statement = "PPO-TD-Ex γ_C = 0.99: more extra transitions do not hurt"
    rule = ("no N ≥ 1 drops below N = 0: every N ≥ 1 has its mean at or above the lower end of N = 0's interval "
            "(holds); some N ≥ 1 lies below N = 0 (does not hold); otherwise inconclusive")  # fmt: skip
    units = _extra_units(ev, 0.99, not_worse)
    specs = [td_ex_spec(0.99, n) for n in EXTRA_TRANSITIONS]
    return [make_part(statement, rule, MOST, units, "task",
                      no_data_reason(ev, specs, UNDISCOUNTED, "PPO-TD-Ex with γ_C = 0.99 (any N)"))]  # fmt: skip


CLAIM_5_RULE = ("every N ≥ 1 drops: N = 0's interval lies above each N ≥ 1's (holds); some N ≥ 1 has its mean "
                "at or above the lower end of N = 0's interval (does not hold); otherwise inconclusive")


def claim_5_part(ev: Evidence, branch: str = DEFAULT_BRANCH) -> PartResult:
    statement = "PPO-TD-Ex γ_C = 1: any N ≥ 1 drops performance on four of six tasks"
    units = _extra_units(ev, 1.0, drops, branch)
    specs = [td_ex_spec(1.0, n, branch) for n in EXTRA_TRANSITIONS]
    mode = "" if branch == DEFAULT_BRANCH else f", {branch} branching"
    reason = no_data_reason(ev, specs, UNDISCOUNTED, f"PPO-TD-Ex with γ_C = 1 (any N{mode})")
    return make_part(statement, CLAIM_5_RULE, paper_count(4, 6), units, "task", reason)


def claim_5(ev: Evidence) -> list[PartResult]:
    return [claim_5_part(ev)]


def claim_6(ev: Evidence) -> list[PartResult]:
    statement = "PPO-FHTD, parameterisation 1: the best H is usually below 1024"
    specs = [fhtd_spec(h, 1) for h in HORIZONS] + [fhtd_spec(1024, 1)]
    return [_best_below_part(ev, specs, MOST, statement, "H < 1024", "PPO-FHTD, parameterisation 1 (any H)")]


def claim_7(ev: Evidence) -> list[PartResult]:
    specs = [fhtd_spec(h, 2) for h in HORIZONS] + [fhtd_spec(1024, 2)]
    h1024, td = specs[-1], td_spec(1.0)
    among, near = [], []
    for task in ev.tasks(UNDISCOUNTED):
        e = ev.estimates(task, specs, UNDISCOUNTED)
        missing = lacking(task, e, [h1024.label], [s.label for s in specs[:-1]])
        best = max(e.values(), key=_rank) if e else None
        among.append(missing or UnitResult(task, not_worse(e[h1024.label], best),
                                           f"{e[h1024.label].text()}; best: {best.text()}", tuple(e.values())))
        pair = ev.estimates(task, [h1024, td], UNDISCOUNTED)
        near.append(lacking(task, pair, [h1024.label, td.label]) or UnitResult(
            task, close(pair[h1024.label], pair[td.label]), f"{pair[h1024.label].text()}; {pair[td.label].text()}",
            tuple(pair.values())))  # fmt: skip
    rule_a = (f"{h1024.label} is among the best: its mean reaches the lower end of the best H's interval (holds); the "
              "best H's interval lies above it (does not hold); otherwise inconclusive")  # fmt: skip
    rule_b = (f"{h1024.label} ≈ {td.label}: each mean lies in the other's interval (holds); the intervals are "
              "disjoint (does not hold); otherwise inconclusive")
    return [
        make_part("PPO-FHTD, parameterisation 2: H = 1024 is almost always among the best", rule_a, paper_count(5, 6),
                  among, "task", no_data_reason(ev, specs, UNDISCOUNTED, "PPO-FHTD, parameterisation 2 (any H)")),
        make_part("FHTD(1024) ≈ PPO-TD(γ_C = 1)", rule_b, MOST, near, "task",
                  no_data_reason(ev, [h1024, td], UNDISCOUNTED, f"{h1024.label} or {td.label}")),
    ]  # fmt: skip


def _pair_units(ev: Evidence, flip: bool, judge: Callable[[dict[str, Estimate]], tuple[str, str]],
                roles: Sequence[str], only: set[str] | None = None) -> list[UnitResult]:  # fmt: skip
    """Scenario 2: per (task, γ) pair with the `roles` present, `judge(estimates by role)` -> (verdict, detail)."""
    units = []
    for task in ev.tasks(DISCOUNTED, flip):
        for gamma in DISCOUNTED_GAMMAS:
            name = f"{task}{' (flipped)' if flip else ''}, γ={gamma:g}"
            if only is not None and name not in only:
                continue
            specs = discounted_specs(gamma, flip)
            e = ev.estimates(task, [specs[r] for r in roles], DISCOUNTED)
            by_role = {r: e[specs[r].label] for r in roles if specs[r].label in e}
            missing = lacking(name, e, [specs[r].label for r in roles])
            units.append(missing or UnitResult(name, *judge(by_role), tuple(e.values())))
    return units


def _judged(rule: Callable[[Estimate, Estimate], str], a: str, b: str) -> Callable[[dict], tuple[str, str]]:
    return lambda e: (rule(e[a], e[b]), f"{e[a].text()}; {e[b].text()}")


def claim_9(ev: Evidence) -> list[PartResult]:
    all_specs = [s for g in DISCOUNTED_GAMMAS for s in discounted_specs(g, False).values()]
    beats_dis = _pair_units(ev, False, _judged(beats, "PPO", "DisPPO"), ("PPO", "DisPPO"))
    part_a = make_part("original tasks: PPO beats DisPPO on 8 of 12 (task, γ)",
                       "PPO lies above DisPPO (holds), below it (does not hold), the intervals overlap (inconclusive)",
                       paper_count(8, 12), beats_dis, "pair",
                       no_data_reason(ev, all_specs, DISCOUNTED, "PPO, DisPPO or AuxPPO (any γ)"))  # fmt: skip
    won = {u.unit for u in beats_dis if u.verdict == HOLDS}
    reason = "no AuxPPO runs there" if won else "PPO beats DisPPO on no (task, γ) pair, so there is nothing to compare"
    improves = _pair_units(ev, False, _judged(beats, "AuxPPO", "DisPPO"), ("AuxPPO", "DisPPO"), won)
    matches = _pair_units(ev, False, _judged(not_worse, "AuxPPO", "PPO"), ("AuxPPO", "PPO"), won)
    return [
        part_a,
        make_part("AuxPPO improves on DisPPO in all of those pairs", "on the pairs where PPO beats DisPPO: AuxPPO lies "
                  "above DisPPO (holds), below it (does not hold), the intervals overlap (inconclusive)", EVERY,
                  improves, "pair", reason),
        make_part("AuxPPO matches PPO in 5 of those 8", "on the pairs where PPO beats DisPPO: AuxPPO's mean reaches "
                  "the lower end of PPO's interval (holds); PPO's interval lies above AuxPPO's (does not hold); "
                  "otherwise inconclusive", paper_count(5, 8), matches, "pair", reason),
    ]  # fmt: skip


def claim_10(ev: Evidence) -> list[PartResult]:
    def both_beat(e: dict[str, Estimate]) -> tuple[str, str]:
        verdict = all_of([beats(e["DisPPO"], e["PPO"]), beats(e["AuxPPO"], e["PPO"])])
        return verdict, f"{e['DisPPO'].text()}; {e['AuxPPO'].text()}; {e['PPO'].text()}"

    units = _pair_units(ev, True, both_beat, ("PPO", "DisPPO", "AuxPPO"))
    specs = [s for g in DISCOUNTED_GAMMAS for s in discounted_specs(g, True).values()]
    rule = ("DisPPO and AuxPPO both lie above PPO (holds; 'a large margin' read as disjoint intervals); PPO lies above "
            "either (does not hold); otherwise inconclusive")  # fmt: skip
    return [make_part("flipped tasks: DisPPO and AuxPPO beat PPO by a large margin on 10 of 12 (task, γ)", rule,
                      paper_count(10, 12), units, "pair",
                      no_data_reason(ev, specs, DISCOUNTED, "PPO, DisPPO or AuxPPO (any γ)",
                                     "on any flipped task (flip step t0 = min{t : γ^t < 0.05})"))]  # fmt: skip


# ---------------------------------------------------------------- claim 8: the chain MRP


MRP_COLUMNS = ("alpha", "gamma", "nre_mean", "nre_std", "re_mean", "re_std", "trials")


def mrp_estimate(row: pd.Series, metric: str) -> Estimate:
    """A normal 95 % interval of the mean over trials, mean ± 1.96 std/√trials (mrp.csv keeps no single trials)."""
    half = stats.norm.ppf(0.5 + LEVEL / 2) * row[f"{metric}_std"] / math.sqrt(row["trials"])
    mean = float(row[f"{metric}_mean"])
    return Estimate(f"{metric.upper()} at γ={row['gamma']:.3g}", mean, mean - half, mean + half, int(row["trials"]))


def claim_8(mrp: pd.DataFrame | None) -> list[PartResult]:
    statement = "MRP: representation error grows with γ"
    rule = ("per α: the NRE at the largest γ lies above the NRE at the smallest γ (holds), below it (does not "
            "hold), the intervals overlap (inconclusive); intervals are mean ± 1.96 std/√trials")
    if mrp is None:
        reason = "no MRP results (pass --mrp DIR, or include `discount-jax mrp`'s directory under RESULTS_DIR)"
        return [make_part(statement, rule, EVERY, [], "α", reason)]
    units = []
    for alpha, rows in mrp.groupby("alpha", sort=True):
        rows = rows.sort_values("gamma")
        low, high = mrp_estimate(rows.iloc[0], "nre"), mrp_estimate(rows.iloc[-1], "nre")
        re_low, re_high = mrp_estimate(rows.iloc[0], "re"), mrp_estimate(rows.iloc[-1], "re")
        rising = int((np.diff(rows["nre_mean"].to_numpy()) > 0).sum())
        detail = (f"{high.text()}; {low.text()}; NRE rises at {rising} of {len(rows) - 1} steps of γ; "
                  f"RE: {re_high.text()}; {re_low.text()} ({beats(re_high, re_low)})")  # fmt: skip
        units.append(UnitResult(f"α={alpha:g}", beats(high, low), detail, (low, high)))
    return [make_part(statement, rule, EVERY, units, "α", "")]


def read_mrp(path: Path) -> pd.DataFrame:
    """`discount-jax mrp`'s table of mean and std of RE and NRE per (α, γ)."""
    if not (Path(path) / "mrp.csv").is_file():
        raise ValueError(f"no mrp.csv in {path}: give the output directory of `discount-jax mrp`")
    table = pd.read_csv(Path(path) / "mrp.csv")
    missing = [c for c in MRP_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{path}/mrp.csv lacks the columns {missing}; expected the output of `discount-jax mrp`")
    return table


# ---------------------------------------------------------------- scale, aggregates, TD-Ex branching


def scale_differences(estimates: Sequence[Estimate], facts: dict[str, dict]) -> list[str]:
    """How the runs behind `estimates` differ from the paper's protocol (empty: they match it)."""
    if not estimates:
        return []
    steps, seeds = sorted({e.steps for e in estimates}), sorted({e.n for e in estimates})
    used = [facts[s] for e in estimates for s in e.sources if s in facts]
    diffs = []
    if steps != [PAPER_STEPS]:
        diffs.append(f"{_span(steps)} steps (paper {PAPER_STEPS:,})")
    if seeds[0] < PAPER_SEEDS:
        diffs.append(f"{_span(seeds)} seeds per configuration (paper {PAPER_SEEDS})")
    num_envs = sorted({f["num_envs"] for f in used}, key=str)
    if num_envs != [PAPER_ENVS_PER_RUN]:
        diffs.append(f"{_span(num_envs)} envs per run (paper {PAPER_ENVS_PER_RUN})")
    searches = sorted({f["search"] for f in used}, key=str)
    if searches != [PAPER_SEARCH]:
        shown = ", ".join(f"{_known(p)} pairs × {_known(s)} seeds" for p, s in searches)
        diffs.append(f"a learning-rate search of {shown} (paper {PAPER_SEARCH[0]} pairs × {PAPER_SEARCH[1]} seeds)")
    physics = sorted({f["physics"] for f in used if not f["physics_default"]})
    if physics:
        diffs.append(f"non-default physics: {', '.join(physics)}")
    return diffs


@dataclasses.dataclass(frozen=True)
class Aggregate:
    """An rliable-style comparison across units: IQM of normalised scores and P(X > Y), with 95 % intervals."""

    comparison: str
    x: str
    y: str
    units: tuple[str, ...]
    tasks: tuple[str, ...]  # the task of each unit
    per_pair: bool  # units are (task, γ) pairs
    iqm_x: tuple[float, float, float]
    iqm_y: tuple[float, float, float]
    improvement: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Comparison:
    """X against Y across units: tasks in scenario 1, (task, γ) pairs in scenario 2 (`x`, `y`: roles there)."""

    x: str
    y: str
    measure: str = UNDISCOUNTED
    flip: bool = False
    specs: tuple[Spec, Spec] | None = None  # scenario 1; scenario 2 takes `discounted_specs(γ, flip)[x or y]`

    @property
    def name(self) -> str:
        where = "" if self.measure == UNDISCOUNTED else (", flipped" if self.flip else ", original")
        return f"{self.x} vs {self.y}{where}"

    def specs_at(self, gamma: float | None) -> tuple[Spec, Spec]:
        if self.specs is not None:
            return self.specs
        specs = discounted_specs(gamma, self.flip)
        return specs[self.x], specs[self.y]


COMPARISONS = (
    Comparison("PPO-TD γ_C=1", "PPO γ_C=1", specs=(td_spec(1.0), ppo_spec(1.0))),
    Comparison("DisPPO", "PPO", DISCOUNTED), Comparison("AuxPPO", "PPO", DISCOUNTED),
    Comparison("DisPPO", "PPO", DISCOUNTED, flip=True), Comparison("AuxPPO", "PPO", DISCOUNTED, flip=True),
    Comparison("PPO-FHTD H=1024", "PPO-TD γ_C=1", specs=(fhtd_spec(1024, 2), td_spec(1.0))),
)  # fmt: skip


def comparison_pairs(ev: Evidence, comparison: Comparison) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """Per unit with both configurations: (unit, task, x, y), x and y min-max normalised over both's runs."""
    measure = comparison.measure
    gammas = (None,) if measure == UNDISCOUNTED else DISCOUNTED_GAMMAS
    pairs = []
    for task in ev.tasks(measure, comparison.flip):
        for gamma in gammas:
            x_spec, y_spec = comparison.specs_at(gamma)
            samples = [ev.sample(task, s, measure) for s in (x_spec, y_spec)]
            if any(s is None for s in samples):
                continue
            scores = [_penalised(s.scores, samples) for s in samples]
            if any(np.isnan(s).any() for s in scores):
                continue
            unit = task if gamma is None else f"{task}, γ={gamma:g}"
            pairs.append((unit, task, *min_max_normalised(*scores)))
    return pairs


def _penalised(scores: np.ndarray, samples: Sequence[Sample]) -> np.ndarray:
    """Diverged runs (NaN) scored as the worst finite score of the samples compared."""
    finite = np.concatenate([s.scores[np.isfinite(s.scores)] for s in samples])
    return np.where(np.isnan(scores), finite.min() if finite.size else np.nan, scores)


def aggregate(comparison: Comparison, pairs, *, reps: int, rng: np.random.Generator) -> Aggregate:
    """IQM of each side (all units' normalised runs pooled) and P(X > Y) over units, stratified by unit."""
    xs, ys = [p[2] for p in pairs], [p[3] for p in pairs]

    def iqm(strata: list[np.ndarray]) -> tuple[float, float, float]:
        point = float(interquartile_mean(np.concatenate(strata)))
        return (point, *stratified_bootstrap(strata, lambda r: interquartile_mean(np.concatenate(r, -1), axis=-1),
                                             reps=reps, rng=rng))  # fmt: skip

    k = len(xs)
    interval = stratified_bootstrap(xs + ys, lambda r: probability_of_improvement(r[:k], r[k:]), reps=reps, rng=rng)
    improvement = (float(probability_of_improvement(xs, ys)), *interval)
    return Aggregate(comparison.name, comparison.x, comparison.y, tuple(p[0] for p in pairs),
                     tuple(p[1] for p in pairs), comparison.measure == DISCOUNTED, iqm(xs), iqm(ys), improvement)


def aggregates(ev: Evidence) -> list[Aggregate | str]:
    """The paper's comparisons across units; a comparison without data is a sentence saying so."""
    out: list[Aggregate | str] = []
    for comparison in COMPARISONS:
        pairs = comparison_pairs(ev, comparison)
        if not pairs:
            out.append(f"{comparison.name}: no unit has final-stage runs of both")
            continue
        rng = np.random.default_rng([ev.seed, zlib.crc32(comparison.name.encode())])
        out.append(aggregate(comparison, pairs, reps=ev.reps, rng=rng))
    return out


def td_ex_branch_modes(ev: Evidence) -> dict[str, PartResult]:
    """Claim 5 in each branching mode present among PPO-TD-Ex γ_C = 1 runs (both: the side-by-side section)."""
    runs = ev.runs
    if runs.empty:
        return {}
    rows = runs[(runs["algorithm"] == "ppo_td_ex") & (runs["selection"] == UNDISCOUNTED)
                & np.isclose(runs["gamma_critic"].astype(float), 1.0)]  # fmt: skip
    present = set(rows["td_ex_branch"])
    modes = [m for m in (DEFAULT_BRANCH, "reference") if m in present] + sorted(present - {DEFAULT_BRANCH, "reference"})
    return {mode: claim_5_part(ev, mode) for mode in modes}


# ---------------------------------------------------------------- the report


# The claims as SPEC §8 states them.
STATEMENTS = {
    1: "PPO: the best γ_C is below 1 on every task; γ_C = 1 usually drops.",
    2: "PPO-TD γ_C = 1 beats PPO γ_C = 1 on four tasks.",
    3: "PPO-TD still prefers γ_C < 1.",
    4: "PPO-TD-Ex γ_C = 0.99: more extra transitions do not hurt.",
    5: "PPO-TD-Ex γ_C = 1: any N ≥ 1 drops performance on four of six tasks.",
    6: "FHTD param 1: the best H is usually below 1024.",
    7: "FHTD param 2: H = 1024 is almost always among the best; FHTD(1024) ≈ PPO-TD(γ_C = 1).",
    8: "MRP: representation error grows with γ.",
    9: "Discounted objective, original tasks: PPO beats DisPPO on 8 of 12 (task, γ); AuxPPO improves on DisPPO in "
       "all 8, matching PPO in 5.",
    10: "Flipped tasks: DisPPO and AuxPPO beat PPO by a large margin on 10 of 12.",
}
SWEEP_CLAIMS = (
    (1, claim_1, UNDISCOUNTED), (2, claim_2, UNDISCOUNTED), (3, claim_3, UNDISCOUNTED), (4, claim_4, UNDISCOUNTED),
    (5, claim_5, UNDISCOUNTED), (6, claim_6, UNDISCOUNTED), (7, claim_7, UNDISCOUNTED), (9, claim_9, DISCOUNTED),
    (10, claim_10, DISCOUNTED),
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Report:
    """Everything REPORT.md says: sources and their scale, the claims, the TD-Ex modes, the aggregates, the MRP."""

    roots: tuple[Path, ...]
    sources: tuple[Source, ...]
    facts: dict[str, dict]
    skipped: tuple[str, ...]
    claims: tuple[ClaimResult, ...]
    td_ex_modes: dict[str, PartResult]
    aggregates: tuple[Aggregate | str, ...]
    mrp: pd.DataFrame | None
    mrp_source: str | None
    reps: int
    seed: int

    def claim(self, number: int) -> ClaimResult:
        return next(c for c in self.claims if c.number == number)


def used_estimates(parts: Sequence[PartResult]) -> list[Estimate]:
    """The estimates behind the verdicts of units with data, each (unit, configuration) once."""
    seen = {(u.unit, e.label): e for p in parts for u in p.units if u.verdict != NO_DATA for e in u.estimates}
    return list(seen.values())


def claim_result(number: int, parts: Sequence[PartResult], measure: str, scale: Sequence[str]) -> ClaimResult:
    verdict = parts[0].verdict if len(parts) == 1 else combine(parts)
    diverged = sum(e.n_diverged for e in used_estimates(parts))
    return ClaimResult(number, STATEMENTS[number], measure, tuple(parts), verdict, tuple(scale), diverged)


def sweep_claim(number: int, parts: Sequence[PartResult], measure: str, facts: dict) -> ClaimResult:
    """A claim checked on sweep runs, with how their scale differs from the paper's."""
    return claim_result(number, parts, measure, scale_differences(used_estimates(parts), facts))


def _mrp_scale(mrp: pd.DataFrame | None) -> tuple[str, ...]:
    if mrp is None or int(mrp["trials"].min()) >= PAPER_MRP_TRIALS:
        return ()
    return (f"{int(mrp['trials'].min()):,} trials per point (paper {PAPER_MRP_TRIALS:,})",)


def build_report(roots: Sequence[Path], *, mrp_dir: Path | None = None, reps: int = DEFAULT_REPS,
                 seed: int = 0) -> Report:  # fmt: skip
    """Reads every results directory under `roots` and checks every claim.

    Raises ValueError when there is nothing to report on: no results directory
    and no MRP results.
    """
    check_int("reps (bootstrap replicates)", reps, minimum=100)
    roots = tuple(Path(r) for r in roots)
    sources, skipped, tables = [], [], []
    for root in roots:
        for path in find_result_dirs(root):
            source = load_source(path, root)
            if source.skipped:
                skipped.append(f"{source.name}: {source.skipped}")
            else:
                sources.append(source)
    facts = {}
    for source in sources:
        runs = final_runs(source)
        facts[source.name] = source_facts(source, runs)
        tables.append(runs)
    mrp_dirs = [Path(mrp_dir)] if mrp_dir is not None else [d for r in roots for d in find_mrp_dirs(r)]
    # Several MRP directories: the one with the most trials.
    mrp_name, mrp_table = max(((str(d), read_mrp(d)) for d in mrp_dirs), key=lambda p: int(p[1]["trials"].min()),
                              default=(None, None))  # fmt: skip
    if not sources and mrp_table is None:
        raise ValueError(f"no results under {', '.join(map(str, roots))}: expected results.csv with a config.json "
                         "beside it (a sweep's directory or `sweep all`'s OUT/NAME/), or mrp.csv"
                         + (f"; skipped {'; '.join(skipped)}" if skipped else ""))  # fmt: skip
    runs = dedupe_runs(pd.concat(tables, ignore_index=True)) if tables else _empty_runs()
    ev = Evidence(runs, facts, reps, seed)
    claims = [sweep_claim(n, fn(ev), measure, facts) for n, fn, measure in SWEEP_CLAIMS]
    claims.insert(7, claim_result(8, claim_8(mrp_table), "normalised representation error", _mrp_scale(mrp_table)))
    return Report(roots, tuple(sources), facts, tuple(skipped), tuple(claims), td_ex_branch_modes(ev),
                  tuple(aggregates(ev)), mrp_table, mrp_name, reps, seed)  # fmt: skip


def _empty_runs() -> pd.DataFrame:
    columns = ["task", *IDENTITY, "flip", "config", "lr_actor", "critic_lr_ratio", "seed", "steps", UNDISCOUNTED,
               DISCOUNTED, "diverged", "selection", "experiment", "source"]  # fmt: skip
    return pd.DataFrame({c: pd.Series(dtype=object) for c in columns})


# ---------------------------------------------------------------- writing


def default_out(roots: Sequence[Path]) -> Path:
    return Path(roots[0]) / "report"


def make_report(roots: Sequence[Path], out: Path | None = None, *, mrp_dir: Path | None = None, force: bool = False,
                reps: int = DEFAULT_REPS, seed: int = 0, figures: bool = True) -> Path:  # fmt: skip
    """Checks the claims against the results under `roots` and writes the report into `out` (default
    `roots[0]/report`); refuses an existing non-empty `out` unless `force`, before reading anything."""
    out = Path(out) if out is not None else default_out(roots)
    for root in roots:
        if not Path(root).is_dir():
            raise ValueError(f"results directory {root} does not exist or is not a directory")
    results.prepare_out_dir(out, force=force)
    report = build_report(roots, mrp_dir=mrp_dir, reps=reps, seed=seed)
    return write_report(report, out, figures=figures)


def write_report(report: Report, out: Path, *, figures: bool = True) -> Path:
    """Writes the figures, `claims.csv`, `estimates.csv` and, last, `REPORT.md` into `out`, each atomically.

    A figure from an earlier report that this one does not draw is removed, so
    the directory holds one report.  Returns the path of REPORT.md.
    """
    out = Path(out)
    drawn = draw_figures(report, out / "figures") if figures else []
    for stale in (out / "figures").glob("*.png") if (out / "figures").is_dir() else []:
        if stale not in {path for path, _ in drawn}:
            stale.unlink()
    results.atomic_write_table(out / "claims.csv", claims_table(report))
    results.atomic_write_table(out / "estimates.csv", estimates_table(report))
    path = out / "REPORT.md"
    results.atomic_write_bytes(path, render(report, [(p.relative_to(out), caption) for p, caption in drawn]).encode())
    return path


def claims_table(report: Report) -> pd.DataFrame:
    """One row per (claim, part, unit): the verdicts, and each claim's and part's verdict."""
    rows = []
    for claim in report.claims:
        for index, part in enumerate(claim.parts):
            base = dict(claim=claim.number, claim_verdict=claim.verdict, part=index + 1, part_verdict=part.verdict)
            for unit in part.units or [UnitResult("", NO_DATA, part.summary)]:
                rows.append({**base, "unit": unit.unit, "verdict": unit.verdict, "detail": unit.detail})
    return pd.DataFrame(rows)


def estimates_table(report: Report) -> pd.DataFrame:
    """One row per estimate behind a verdict: claim, part, unit, configuration, mean, interval, runs."""
    rows = []
    for claim in report.claims:
        for index, part in enumerate(claim.parts):
            for unit in part.units:
                for e in unit.estimates:
                    rows.append(dict(claim=claim.number, part=index + 1, unit=unit.unit, **dataclasses.asdict(e)))
    table = pd.DataFrame(rows)
    if len(table):
        table["sources"] = table["sources"].map(lambda s: ";".join(s))
    return table


def draw_figures(report: Report, directory: Path) -> list[tuple[Path, str]]:
    """One figure per experiment (a panel per task, mean ± s.e. over the final seeds) and the MRP's two."""
    drawn, names = [], set()
    for source in report.sources:
        metric = source.config.get("metric")
        if not isinstance(metric, str) or metric not in source.table.columns:
            continue
        name = _figure_name(source.name, names)
        title = source.config.get("title") or source.config.get("experiment") or source.name
        path = plots.plot_experiment(source.table, metric, directory / f"{name}.png", title=title, stage="final",
                                     scale=source.config.get("scale"))
        drawn.append((path, figure_caption(source, metric)))
    if report.mrp is not None:
        from discount_jax import mrp

        nre, re_ = (Path(p) for p in mrp.plot_mrp(report.mrp, str(directory)))
        trials = int(report.mrp["trials"].min())
        drawn.append((nre, f"Chain MRP ({report.mrp_source}): normalised representation error against γ, one curve "
                           f"per α, mean ± 1 std over {trials:,} trials."))  # fmt: skip
        drawn.append((re_, f"Chain MRP: representation error (not normalised), mean ± 1 std over {trials:,} trials."))
    return drawn


def _figure_name(source_name: str, taken: set[str]) -> str:
    name = "".join(c if c.isalnum() or c in "-_." else "-" for c in source_name).strip("-.") or "results"
    while name in taken:
        name += "-"
    taken.add(name)
    return name


def figure_caption(source: Source, metric: str) -> str:
    """The chosen learning rates per (task, configuration) and how many final seeds each curve averages."""
    final = source.table[source.table["stage"].astype(str) == "final"]
    keys = [k for k in ("task", "flip", "config") if k in final]
    seeds = final.groupby(keys, sort=False)["seed"].nunique()
    chosen = source.chosen
    if chosen is None or not {"task", "config", "lr_actor", "critic_lr_ratio"} <= set(chosen.columns):
        chosen = final.drop_duplicates(keys)
    curves: dict[str, list[str]] = {}  # "α_A=…, β=…" -> the curves that chose it
    for row in chosen.to_dict("records"):
        flip = " (flipped)" if str(row.get("flip", False)).lower() in ("true", "1") else ""
        rate = f"α_A={float(row['lr_actor']):.3g}, β={float(row['critic_lr_ratio']):g}"
        curves.setdefault(rate, []).append(f"{row['task']}{flip} {row['config']}")
    rates = [f"{rate} for every curve" if len(curves) == 1 else f"{rate} for {', '.join(names)}"
             for rate, names in curves.items()]  # fmt: skip
    n = _span(sorted(set(int(s) for s in seeds)))
    return (f"{source.config.get('title', source.name)} ({source.name}): {plots.metric_label(metric)}, the "
            f"10-episode average, mean ± s.e. over {n} seeds (final stage) against environment steps. "
            f"Chosen learning rates: {'; '.join(rates)}.")  # fmt: skip


def render(report: Report, figures: Sequence[tuple[Path, str]]) -> str:
    """REPORT.md: the headline, the scale of every source, the method, each claim, TD-Ex modes, aggregates, figures."""
    sections = [_headline(report), _scale_section(report), _method_section(report), _claims_section(report),
                _td_ex_section(report), _aggregate_section(report), _figure_section(figures)]  # fmt: skip
    if report.skipped:
        sections.append("## Skipped directories\n\n" + "\n".join(f"- {s}" for s in report.skipped))
    return "\n\n".join(sections) + "\n"


def _headline(report: Report) -> str:
    lines = ["# Reproduction report: A Deeper Look at Discounting Mismatch in Actor-Critic Algorithms", "",
             f"Results read from {', '.join(f'`{r}`' for r in report.roots)}"
             + (f"; MRP results from `{report.mrp_source}`" if report.mrp_source else "") + ".", "", "## Headline", ""]
    reduced = [c for c in report.claims if c.scale and c.verdict != NO_DATA]
    if reduced:
        lines += [f"**Checked at a reduced scale** (paper: {PAPER_STEPS:,} steps, {PAPER_SEEDS} final seeds, "
                  f"{PAPER_ENVS_PER_RUN} env per run, a search of {PAPER_SEARCH[0]} (α_A, β) pairs × "
                  f"{PAPER_SEARCH[1]} seeds): claims {', '.join(str(c.number) for c in reduced)}. A verdict at a "
                  "reduced scale says what these runs show, not what the paper's protocol would.", ""]  # fmt: skip
    lines += ["| claim | the paper says | verdict | scale |", "|---|---|---|---|"]
    for c in report.claims:
        scale = "reduced: " + "; ".join(c.scale) if c.scale else ("—" if c.verdict == NO_DATA else "the paper's")
        lines.append(f"| {c.number} | {c.statement} | **{c.verdict}** | {scale} |")
    return "\n".join(lines)


def _scale_section(report: Report) -> str:
    lines = ["## The results and their scale", "",
             "| source | experiment | scale | selection | steps | seeds per configuration | envs per run | search "
             "(pairs × seeds) | physics | device | versions | final runs | diverged |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for f in report.facts.values():
        pairs, seeds = (v if v is not None else "?" for v in f["search"])
        lines.append(f"| {f['source']} | {f['experiment']} | {f['scale']} | {f['selection']} | {_span(f['steps'])} | "
                     f"{_span(sorted(set(f['seeds'])))} | {f['num_envs'] if f['num_envs'] is not None else '?'} | "
                     f"{pairs} × {seeds} | {f['physics']} | {f['device']} | {f['versions']} | {f['final_runs']} | "
                     f"{f['diverged']} |")  # fmt: skip
    if not report.facts:
        lines.append("| (no sweep results) | | | | | | | | | | | | |")
    return "\n".join(lines)


def _method_section(report: Report) -> str:
    return "\n".join([
        "## Method", "",
        f"- **Runs**: final-stage runs only. A configuration is named by its hyper-parameter columns "
        f"({', '.join(IDENTITY)}), not by labels or experiment names; a run several experiments share counts once. "
        "Where one configuration appears at several learning rates or scales, the variant with the most steps, then "
        "the most seeds, is used and the others are counted as ignored (`estimates.csv`).",
        f"- **Measure**: scenario 1 (claims 1–7) {MEASURES[UNDISCOUNTED]} (`{UNDISCOUNTED}`); scenario 2 (claims "
        f"9–10) {MEASURES[DISCOUNTED]} (`{DISCOUNTED}`). A run counts for a scenario only if its experiment chose "
        "learning rates by that measure.",
        "- **Diverged runs** (`diverged` set at the last row, or a non-finite measure) score the lowest finite score "
        "of the runs compared on that task or pair; they are counted per claim and per estimate.",
        f"- **Intervals**: 95 % percentile bootstrap of the mean, {report.reps:,} replicates, seeds resampled within "
        f"each (task, configuration) (seed {report.seed}). A configuration with one run has no interval. "
        "\"A lies above B\": A's interval lies wholly above B's.",
        "- **Verdicts** per unit (task, (task, γ) pair, or MRP α): holds, does not hold, inconclusive, or no data "
        "(naming what is missing). A claim's verdict counts units against a quota: with r units needed among the n "
        "with data, it holds if at least r hold, does not hold if fewer than r would hold even with every "
        "inconclusive unit counted as holding, and is inconclusive otherwise. A claim of several parts holds only if "
        "every part holds; a part without data makes it inconclusive.",
        "- **Aggregates** across units (rliable's estimators, computed here with numpy): interquartile mean of "
        "scores min-max normalised per unit over the runs of both configurations compared (0: the lowest run, 1: the "
        "highest), and the probability of improvement P(X > Y) (Mann-Whitney, averaged over units; no normalisation "
        "needed), each with a 95 % stratified-bootstrap interval (runs resampled within each unit).",
    ])  # fmt: skip


def _claims_section(report: Report) -> str:
    blocks = ["## The claims"]
    for c in report.claims:
        scale = f" Checked at a reduced scale: {'; '.join(c.scale)}." if c.scale and c.verdict != NO_DATA else ""
        lines = [f"### Claim {c.number}: {c.verdict}", "", f"*{c.statement}*{scale}", "",
                 f"Measure: {MEASURES.get(c.measure, c.measure)}. Diverged runs among those compared: "
                 f"{c.diverged}."]  # fmt: skip
        for index, part in enumerate(c.parts):
            title = f"Part {chr(ord('a') + index)}: {part.statement}" if len(c.parts) > 1 else "Verdict"
            lines += ["", f"**{title} — {part.verdict}.** {part.summary}.", "",
                      f"Per unit: {part.rule}. The claim's count: {part.quota}."]  # fmt: skip
            if part.units:
                lines += ["", "| unit | verdict | compared: mean [95 % interval] (runs) |", "|---|---|---|"]
                lines += [f"| {u.unit} | {u.verdict} | {u.detail} |" for u in part.units]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _td_ex_section(report: Report) -> str:
    title = "## PPO-TD-Ex: paper branching against reference branching (claim 5)"
    modes = report.td_ex_modes
    if not {DEFAULT_BRANCH, "reference"} <= set(modes):
        present = ", ".join(modes) or "none"
        return (f"{title}\n\nBranching modes among PPO-TD-Ex γ_C = 1 runs: {present}. Both are needed for the "
                "side-by-side comparison (run PPO-TD-Ex with td_ex_branch='reference' beside the default 'paper').")
    lines = [title, "", "Claim 5's rule in each mode: " + CLAIM_5_RULE + ".", "",
             "| task | " + " | ".join(f"{m} mode" for m in modes) + " |", "|---|" + "---|" * len(modes)]  # fmt: skip
    tasks = list(dict.fromkeys(u.unit for part in modes.values() for u in part.units))
    for task in tasks:
        cells = []
        for part in modes.values():
            unit = next((u for u in part.units if u.unit == task), None)
            cells.append(f"**{unit.verdict}**: {unit.detail}" if unit else "no data")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += [""] + [f"- {mode} mode: the drop at γ_C = 1 {_drop_phrase(part)}" for mode, part in modes.items()]
    return "\n".join(lines)


def _drop_phrase(part: PartResult) -> str:
    if part.verdict == NO_DATA:
        return f"cannot be checked ({part.summary})"
    appears = {HOLDS: "appears", FAILS: "does not appear", INCONCLUSIVE: "is inconclusive"}[part.verdict]
    return f"{appears} (claim 5 {part.verdict}: {part.summary})"


def _aggregate_section(report: Report) -> str:
    lines = ["## Aggregates across tasks", "", "Interquartile means of min-max normalised scores and the probability "
             "of improvement, each with its 95 % stratified-bootstrap interval (see Method).", "",
             "| comparison | X | Y | units | IQM of X | IQM of Y | P(X > Y) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    notes = []
    for a in report.aggregates:
        if isinstance(a, str):
            notes.append(f"- {a}")
            continue
        tasks = ", ".join(dict.fromkeys(a.tasks))
        units = f"{len(a.units)} (task, γ) pairs on {tasks}" if a.per_pair else f"{len(a.units)} tasks ({tasks})"
        lines.append(f"| {a.comparison} | {a.x} | {a.y} | {units} | {_interval(a.iqm_x)} | {_interval(a.iqm_y)} | "
                     f"{_interval(a.improvement)} |")  # fmt: skip
    return "\n".join(lines + ([""] + notes if notes else []))


def _figure_section(figures: Sequence[tuple[Path, str]]) -> str:
    if not figures:
        return "## Figures\n\nNo figures drawn."
    shown = [f"![{path.stem}]({path.as_posix()})\n\n*{caption}*" for path, caption in figures]
    return "## Figures\n\n" + "\n\n".join(shown)


def _known(value: Any) -> str:
    return "?" if value is None else str(value)


def _interval(value: tuple[float, float, float]) -> str:
    return f"{value[0]:.2f} [{value[1]:.2f}, {value[2]:.2f}]"


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "–"
    if abs(x) < 1e-9:  # float noise around 0
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.1f}" if abs(x) >= 10 else f"{x:.3g}"


def _span(values: Sequence[Any]) -> str:
    """`a` or `a–b` for a sorted list of values (numbers with thousands separators)."""
    shown = [f"{v:,}" if isinstance(v, (int, np.integer)) else str(v) for v in values]
    if not shown:
        return "?"
    return shown[0] if len(shown) == 1 else f"{shown[0]}–{shown[-1]}"

