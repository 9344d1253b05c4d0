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


# --------------------------------------------------------------------------
# The figures: inspected as matplotlib objects (learning_curve_figure), not rendered
# --------------------------------------------------------------------------

SIX_TASKS = ["halfcheetah", "walker2d", "hopper", "ant", "humanoid", "humanoidstandup"]


def six_task_table():
    """The final stage of CONFIGS on six tasks (task k's values: halfcheetah's × (k + 1))."""
    one = pd.DataFrame([row("halfcheetah", False, c, "final", s, i)
                        for c in CONFIGS for s in SEEDS for i in ITERATIONS])
    return pd.concat([one.assign(task=t, episode_return=one.episode_return * (k + 1))
                      for k, t in enumerate(SIX_TASKS)], ignore_index=True)


def search_with_distinct_pairs(table):
    """The fixture's search rows, with a known offset per learning-rate pair: 1e5 α_A + 7 β."""
    search = table[table.stage == "search"].copy()
    search["episode_return"] += 1e5 * search.lr_actor + 7.0 * search.critic_lr_ratio
    return search


def visible_axes(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def panel(fig, title):
    (ax,) = [ax for ax in visible_axes(fig) if ax.get_title() == title]
    return ax


def grid_shape(fig):
    return visible_axes(fig)[0].get_subplotspec().get_gridspec().get_geometry()


def test_the_panels_of_one_task_share_a_y_range(table):
    fig = plots.learning_curve_figure(table, "episode_return")
    original, flipped, ant = (panel(fig, t) for t in ("halfcheetah", "halfcheetah (flipped)", "ant"))
    assert original.get_ylim() == flipped.get_ylim()
    low, high = original.get_ylim()  # the shared range holds both panels' curves (halfcheetah's ~0, flipped's ~1000)
    assert low < base_value("halfcheetah", False, CONFIGS[0]) and high > base_value("halfcheetah", True, CONFIGS[1])
    assert ant.get_ylim() != original.get_ylim()  # another task: its own range (returns differ in scale)
    fig = plots.learning_curve_figure(table, "episode_return", sharey="figure")
    assert len({ax.get_ylim() for ax in visible_axes(fig)}) == 1
    with pytest.raises(ValueError, match="sharey"):
        plots.learning_curve_figure(table, "episode_return", sharey="row")


def test_the_search_panels_of_one_task_share_a_y_range(table):
    fig = plots.learning_curve_figure(search_with_distinct_pairs(table), "episode_return", stage="search")
    for task in ("halfcheetah", "ant"):
        limits = {ax.get_ylim() for ax in visible_axes(fig) if ax.get_title().startswith(task)}
        assert len(limits) == 1, task
    assert panel(fig, f"ant\n{CONFIGS[0]}").get_ylim() != panel(fig, f"halfcheetah\n{CONFIGS[0]}").get_ylim()


def test_every_row_has_its_y_label_and_every_column_its_x_label():
    fig = plots.learning_curve_figure(six_task_table(), "episode_return")
    assert grid_shape(fig) == (2, 3)
    label = plots.metric_label("episode_return")
    for ax in visible_axes(fig):
        first_in_row = ax.get_subplotspec().colspan.start == 0
        assert ax.get_ylabel() == (label if first_in_row else ""), ax.get_title()
    assert [ax.get_title() for ax in visible_axes(fig) if ax.get_ylabel()] == ["halfcheetah", "ant"]
    # Five panels in 2 × 3: the third column's x label is on its only panel, in the first row.
    fig = plots.learning_curve_figure(six_task_table().query("task != 'humanoidstandup'"), "episode_return")
    labelled = [ax.get_title() for ax in visible_axes(fig) if ax.get_xlabel() == "Environment steps"]
    assert labelled == ["hopper", "ant", "humanoid"]


def test_six_tasks_make_a_grid_of_two_rows_and_three_columns():
    fig = plots.learning_curve_figure(six_task_table(), "episode_return")
    assert grid_shape(fig) == (2, 3)
    assert [ax.get_title() for ax in visible_axes(fig)] == SIX_TASKS  # row by row, in the table's order
    width, height = fig.get_size_inches()
    assert width <= 10 and height < width


def test_the_search_figure_wraps_a_task_s_configurations_into_rows_of_three(table):
    """Five configurations on one task (the tiny sweep's shape): 2 rows × 3, not a 1 × 5 strip."""
    search = table[(table.stage == "search") & (table.task == "ant") & (table.config == CONFIGS[0])]
    five = pd.concat([search.assign(config=f"PPO γC={g}") for g in (0.95, 0.97, 0.99, 0.995, 1)],
                     ignore_index=True)
    fig = plots.learning_curve_figure(five, "episode_return", stage="search")
    assert grid_shape(fig) == (2, 3) and len(visible_axes(fig)) == 5
    # With several (task, flip), each starts a row: the fixture's three, two configurations each -> 3 × 2.
    assert grid_shape(plots.learning_curve_figure(table, "episode_return", stage="search")) == (3, 2)


def chosen_table():
    """A chosen pair per (task, flip, config) of the fixture, all four pairs used, one panel without a choice."""
    pairs = [(1.5e-4, 1.0), (1.5e-4, 3.0), (3e-4, 1.0), (3e-4, 3.0), (3e-4, 3.0)]
    panels = [(t, f, c) for t, f in VARIANTS for c in CONFIGS][:len(pairs)]  # ant's second config: no choice
    return pd.DataFrame([dict(task=t, config=c, flip=f, lr_actor=lr, critic_lr_ratio=beta, search_episode_return=0.0)
                         for (t, f, c), (lr, beta) in zip(panels, pairs)])


def test_the_chosen_pair_is_starred_at_its_last_point_and_drawn_bold(table):
    chosen = chosen_table()
    fig = plots.learning_curve_figure(search_with_distinct_pairs(table), "episode_return", stage="search",
                                      chosen=chosen)
    last_steps = len(ITERATIONS) * STEPS_PER_ITERATION
    for r in chosen.itertuples():
        ax = panel(fig, f"{plots._panel_title(r.task, r.flip)}\n{r.config}")
        (star,) = [line for line in ax.lines if line.get_marker() == "*"]
        # Last iteration, search seeds 100-102 (mean 101), the pair's offset.
        expected = (base_value(r.task, r.flip, r.config) + 10.0 * ITERATIONS[-1] + 101.0
                    + 1e5 * r.lr_actor + 7.0 * r.critic_lr_ratio)
        assert star.get_xdata()[0] == last_steps
        assert star.get_ydata()[0] == pytest.approx(expected)
        (bold,) = [line for line in ax.lines if line.get_linewidth() > 2 and line.get_marker() != "*"]
        assert bold.get_label() == plots._search_label(r.lr_actor, r.critic_lr_ratio)
    unchosen = panel(fig, f"ant\n{CONFIGS[1]}")
    assert not [line for line in unchosen.lines if line.get_marker() == "*"]
    assert plots.CHOSEN_LABEL in [t.get_text() for t in fig.legends[0].get_texts()]
    # Without a chosen table (or in the final figure) nothing is starred.
    for fig in (plots.learning_curve_figure(table, "episode_return", stage="search"),
                plots.learning_curve_figure(table, "episode_return", chosen=chosen)):
        assert not [line for ax in fig.axes for line in ax.lines if line.get_marker() == "*"]
        assert plots.CHOSEN_LABEL not in [t.get_text() for t in fig.legends[0].get_texts()]
    with pytest.raises(ValueError, match="critic_lr_ratio"):
        plots.learning_curve_figure(table, "episode_return", stage="search",
                                    chosen=chosen.drop(columns="critic_lr_ratio"))


def test_every_figure_says_its_band_is_the_mean_and_se_over_n_seeds(table):
    fig = plots.learning_curve_figure(table, "episode_return", title="Toy")
    assert fig.get_suptitle().splitlines() == ["Toy", "mean ± s.e. over 3 seeds"]
    search = plots.learning_curve_figure(table, "episode_return", stage="search")
    assert search.get_suptitle() == "mean ± s.e. over 3 seeds"
    # One configuration with two seeds only: the counts differ between curves.
    fewer = table[~((table.config == CONFIGS[1]) & (table.seed == 2))]
    assert plots.learning_curve_figure(fewer, "episode_return").get_suptitle() == "mean ± s.e. over n = 2–3 seeds"
    one = table[table.seed == 0]
    assert plots.learning_curve_figure(one, "episode_return").get_suptitle().startswith("mean over 1 seed")


def test_a_tiny_scale_figure_says_it_is_a_smoke_test(table):
    def notes(fig):
        return [fig.get_suptitle(), *(t.get_text() for t in fig.texts)]

    for stage in ("final", "search"):
        tiny = notes(plots.learning_curve_figure(table, "episode_return", stage=stage, scale="tiny"))
        assert plots.TINY_NOTE in tiny[0].splitlines() and plots.SMOKE_TEST_MARK in tiny
        for scale in (None, "gpu-small"):
            other = notes(plots.learning_curve_figure(table, "episode_return", stage=stage, scale=scale))
            assert not any("smoke" in text.lower() for text in other), scale


def test_plot_dir_passes_the_scale_and_the_chosen_pairs(tmp_path, table, monkeypatch):
    results = write_results(tmp_path / "results", table)
    config = json.loads((results / "config.json").read_text())
    (results / "config.json").write_text(json.dumps({**config, "scale": "tiny"}))
    chosen_table().to_csv(results / "chosen_lr.csv", index=False)
    calls = {}
    monkeypatch.setattr(plots, "plot_experiment", lambda df, metric, path, **kw: calls.setdefault(kw["stage"], kw))
    plots.plot_dir(results)
    assert calls["final"]["scale"] == calls["search"]["scale"] == "tiny"
    assert calls["final"]["chosen"] is None
    pd.testing.assert_frame_equal(calls["search"]["chosen"], chosen_table())
