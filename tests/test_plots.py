"""Learning curves and figures from a synthetic result table with known values."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from discount_jax import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
VARIANTS = [("halfcheetah", False), ("halfcheetah", True), ("ant", False)]
CONFIGS = ["PPO γC=0.99", "PPO γC=1"]
SEEDS = [0, 1, 2]
ITERATIONS = range(5)
STEPS_PER_ITERATION = 500_000


def base_value(task, flip, config):
    return 100.0 * ["halfcheetah", "ant"].index(task) + 1000.0 * flip + 50.0 * CONFIGS.index(config)


def value(task, flip, config, seed, iteration):
    """Known metric: a per-curve offset + 10 per iteration + the seed."""
    return base_value(task, flip, config) + 10.0 * iteration + seed


def row(task, flip, config, stage, seed, iteration, lr_actor=3e-4, ratio=1.0):
    return {
        "experiment": "toy", "task": task, "flip": flip, "config": config,
        "stage": stage, "seed": seed, "iteration": iteration,
        "env_steps": (iteration + 1) * STEPS_PER_ITERATION,
        "episode_return": value(task, flip, config, seed, iteration),
        "episode_length": 1000.0, "diverged": False,
        "algorithm": "ppo", "gamma_critic": 0.99, "lr_actor": lr_actor,
        "critic_lr_ratio": ratio,
    }


def set_entry(df, metric_value, *, diverged=None, **where):
    mask = np.logical_and.reduce([df[k] == v for k, v in where.items()])
    assert mask.any()
    df.loc[mask, "episode_return"] = metric_value
    if diverged is not None:
        df.loc[mask, "diverged"] = diverged


@pytest.fixture
def table():
    rows = [row(t, f, c, "final", s, i)
            for t, f in VARIANTS for c in CONFIGS for s in SEEDS for i in ITERATIONS]
    rows += [row(t, f, c, "search", 100 + s, i, lr, ratio)
             for t, f in VARIANTS for c in CONFIGS for s in SEEDS for i in ITERATIONS
             for lr in (1.5e-4, 3e-4) for ratio in (1.0, 3.0)]
    df = pd.DataFrame(rows)
    # Iteration 0: only seed 0 has completed an episode (n = 1).
    set_entry(df, np.nan, stage="final", iteration=0, seed=1)
    set_entry(df, np.nan, stage="final", iteration=0, seed=2)
    # One missing entry mid-run (n = 2).
    set_entry(df, np.nan, stage="final", task="halfcheetah", flip=False,
              config=CONFIGS[0], iteration=2, seed=1)
    # No run has a value at all (n = 0).
    set_entry(df, np.nan, stage="final", task="halfcheetah", flip=True,
              config=CONFIGS[1], iteration=0, seed=0)
    # A run that diverges at iteration 3: inf there, a finite garbage value after.
    set_entry(df, np.inf, diverged=True, stage="final", task="ant",
              config=CONFIGS[1], iteration=3, seed=2)
    set_entry(df, 1e9, diverged=True, stage="final", task="ant",
              config=CONFIGS[1], iteration=4, seed=2)
    return df


def curve_point(curves, task, flip, config, iteration):
    mask = ((curves.task == task) & (curves.flip == flip) & (curves.config == config)
            & (curves.env_steps == (iteration + 1) * STEPS_PER_ITERATION))
    assert mask.sum() == 1
    return curves[mask].iloc[0]


def test_learning_curves_mean_and_se(table):
    curves = plots.learning_curves(table, "episode_return")
    assert len(curves) == len(VARIANTS) * len(CONFIGS) * len(ITERATIONS)
    assert list(curves.columns) == ["task", "flip", "config", "env_steps",
                                    "mean", "se", "n", "n_diverged"]

    # Full step, seeds 0, 1, 2: mean = base + 10 i + 1, SE = std([0,1,2]) / sqrt 3.
    p = curve_point(curves, "halfcheetah", True, CONFIGS[0], 3)
    assert p.n == 3
    assert p["mean"] == pytest.approx(base_value("halfcheetah", True, CONFIGS[0]) + 31.0)
    assert p.se == pytest.approx(1.0 / math.sqrt(3.0))

    # n = 1 at iteration 0: the value of seed 0, SE 0.
    p = curve_point(curves, "ant", False, CONFIGS[0], 0)
    assert (p.n, p.se) == (1, 0.0)
    assert p["mean"] == pytest.approx(base_value("ant", False, CONFIGS[0]))

    # A NaN entry: seeds 0 and 2 only; values +20, +22 -> mean +21, SE = sqrt(2)/sqrt(2).
    p = curve_point(curves, "halfcheetah", False, CONFIGS[0], 2)
    assert p.n == 2
    assert p["mean"] == pytest.approx(base_value("halfcheetah", False, CONFIGS[0]) + 21.0)
    assert p.se == pytest.approx(1.0)

    # No usable value: the row is kept, mean and SE NaN.
    p = curve_point(curves, "halfcheetah", True, CONFIGS[1], 0)
    assert p.n == 0 and np.isnan(p["mean"]) and np.isnan(p.se)


def test_learning_curves_hold_a_diverged_run_at_its_last_usable_value(table):
    curves = plots.learning_curves(table, "episode_return")
    base = base_value("ant", False, CONFIGS[1])
    held = base + 10.0 * 2 + 2  # seed 2's value at iteration 2, the last before it diverged
    for iteration in (3, 4):  # inf, then a finite value flagged diverged: both replaced by the held value
        p = curve_point(curves, "ant", False, CONFIGS[1], iteration)
        assert (p.n, p.n_diverged) == (3, 1)
        values = [base + 10.0 * iteration, base + 10.0 * iteration + 1, held]
        assert p["mean"] == pytest.approx(np.mean(values))
        assert p.se == pytest.approx(np.std(values, ddof=1) / math.sqrt(3))
    assert curve_point(curves, "ant", False, CONFIGS[1], 2).n_diverged == 0


def test_the_legend_gives_each_curve_its_run_count_and_the_runs_that_diverged(table):
    labels = plots._counted_labels(plots.learning_curves(table, "episode_return"))
    assert labels == {CONFIGS[0]: f"{CONFIGS[0]} (n=3)", CONFIGS[1]: f"{CONFIGS[1]} (n=3, 1 diverged)"}


def test_learning_curves_search_stage_by_learning_rate(table):
    curves = plots.learning_curves(table, "episode_return", stage="search",
                                   by=("config", "lr_actor", "critic_lr_ratio"))
    assert len(curves) == len(VARIANTS) * len(CONFIGS) * len(ITERATIONS) * 4
    assert (curves.n == 3).all()
    expected = [base_value(t, f, c) + 10.0 * (s // STEPS_PER_ITERATION - 1) + 101.0
                for t, f, c, s in curves[["task", "flip", "config", "env_steps"]]
                .itertuples(index=False)]
    np.testing.assert_allclose(curves["mean"], expected)


def test_learning_curves_errors(table):
    with pytest.raises(ValueError, match="no_such_metric"):
        plots.learning_curves(table, "no_such_metric")
    with pytest.raises(ValueError, match="empty"):
        plots.learning_curves(table.iloc[:0], "episode_return")
    with pytest.raises(ValueError, match="stage"):
        plots.learning_curves(table[table.stage == "search"], "episode_return")


def write_results(directory, table, metric="episode_return"):
    directory.mkdir(exist_ok=True)
    table.to_csv(directory / "results.csv", index=False)
    config = {"experiment": "toy", "metric": metric, "title": "Toy experiment"}
    (directory / "config.json").write_text(json.dumps(config))
    return directory


def assert_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 1024


def test_plot_dir_writes_figures_and_refuses_to_overwrite(tmp_path, table):
    results = write_results(tmp_path / "results", table)
    paths = plots.plot_dir(results)
    assert paths == [results / "plots" / "toy.png", results / "plots" / "toy-search.png"]
    for path in paths:
        assert_png(path)
    assert sorted(p.name for p in (results / "plots").iterdir()) == ["toy-search.png", "toy.png"]

    with pytest.raises(FileExistsError, match="toy.png"):
        plots.plot_dir(results)
    (results / "plots" / "toy.png").write_bytes(b"stale")
    assert plots.plot_dir(results, force=True) == paths
    assert_png(results / "plots" / "toy.png")


def test_plot_dir_without_search_stage(tmp_path, table):
    results = write_results(tmp_path / "results", table[table.stage == "final"])
    assert plots.plot_dir(results) == [results / "plots" / "toy.png"]


def test_plot_dir_errors(tmp_path, table):
    with pytest.raises(ValueError, match="no_such_metric"):
        plots.plot_dir(write_results(tmp_path / "a", table, metric="no_such_metric"))
    with pytest.raises(ValueError, match="empty"):
        plots.plot_dir(write_results(tmp_path / "b", table.iloc[:0]))
    assert not (tmp_path / "a" / "plots").exists()


def test_plot_experiment_returns_path(tmp_path, table):
    out = plots.plot_experiment(table, "episode_length", tmp_path / "fig" / "len.png")
    assert out == tmp_path / "fig" / "len.png"
    assert_png(out)


def test_format_steps():
    steps = (0, 500, 5_000, 500_000, 1_000_000, 1_250_000, 2_500_000)
    assert [plots.format_steps(x) for x in steps] == [
        "0", "500", "5k", "0.5M", "1.0M", "1.25M", "2.5M"]
