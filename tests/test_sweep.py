"""A tiny sweep end to end: the search -> final hand-off, resume and its identity, sharding, refusing to overwrite,
and the package's layering (no module imports the command line)."""

import dataclasses
import inspect
import json
import os
import shutil
import subprocess
import sys
import tarfile
import textwrap
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

import discount_jax as dj
import resume_probe
from discount_jax import api, checkpoints, cli, envs, experiment as E, merge, plan, programs, resume, runner, selection, sweep

EXPERIMENT_FILE = textwrap.dedent(
    """
    from discount_jax.experiment import Config, Experiment

    # A user's own experiment: one small file.
    EXPERIMENT = Experiment(
        name="probe-discounted",
        title="Probe, discounted objective",
        tasks=("probe",),
        tiny_tasks=("probe",),
        configs=(
            Config.of("PPO", "ppo", gamma_critic=0.9, gamma=0.9, flip_gamma=0.9),
            Config.of("DisPPO", "dis_ppo", gamma_critic=0.9, gamma=0.9, gamma_actor=0.9, flip_gamma=0.9),
            Config.of("AuxPPO", "aux_ppo", gamma_critic=0.9, gamma=0.9, gamma_actor=0.9, flip_gamma=0.9),
        ),
        flips=(False, True),
        metric="episode_discounted_return",
        selection="selection_discounted_return",
    )
    """
)
SCALE = E.Scale(
    total_steps=1024, seeds=1, search_seeds=1, lr_grid=((3e-4, 3.0), (1e-3, 1.0)), rollout_length=256,
    num_minibatches=4, epochs=2, chunk_iterations=1,
)  # fmt: skip
NUMERIC = ["episode_return", "episode_discounted_return", "critic_loss", "actor_loss", "approx_kl", "env_steps"]


@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("experiments") / "probe_discounted.py"
    path.write_text(EXPERIMENT_FILE)
    return path


@pytest.fixture(scope="module")
def full_sweep(experiment_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "full"
    experiment = E.load_experiment(str(experiment_file))
    table = sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False)[experiment.name]
    return experiment, out, table


def test_sweep_runs_search_then_final_with_the_chosen_learning_rates(full_sweep):
    experiment, out, table = full_sweep
    search, final = table[table.stage == "search"], table[table.stage == "final"]
    assert search.run.nunique() == 3 * 2 * 2 and final.run.nunique() == 3 * 2
    chosen = pd.read_csv(out / "chosen_lr.csv")
    # Recompute the winner from the search table: mean over seeds of the last selection value.
    last = search[search.iteration == search.iteration.max()]
    for row in chosen.itertuples():
        mine = last[(last.config == row.config) & (last.flip == row.flip)]
        best = mine.groupby(["lr_actor", "critic_lr_ratio"])["selection_discounted_return"].mean().idxmax()
        assert (row.lr_actor, row.critic_lr_ratio) == pytest.approx(best)
        runs = final[(final.config == row.config) & (final.flip == row.flip)]
        assert np.allclose(runs.lr_actor, row.lr_actor) and np.allclose(runs.critic_lr_ratio, row.critic_lr_ratio)
    assert set(search.seed) == {0} and set(final.seed) == {1000}  # disjoint seeds
    flipped = final[final.flip]
    assert (flipped.flip_t0 == 29).all() and final[~final.flip].flip_t0.isna().all()
    config = json.loads((out / "config.json").read_text())
    assert config["metric"] == "episode_discounted_return" and config["versions"]["jax"]
    assert {"compile_s", "run_s"} <= set(config["stages"]["probe-search"]) and config["device"]["platform"] == "cpu"
    for png in ("probe-discounted.png", "probe-discounted-search.png"):
        data = (out / "plots" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_killed_sweep_resumes_to_identical_results(full_sweep, tmp_path):
    experiment, full_out, _ = full_sweep
    out = tmp_path / "killed"
    with pytest.raises(runner.SweepInterrupted):
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, stop_after=("probe-search", 2))
    with pytest.raises(FileExistsError, match="--resume"):
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False)
    with pytest.raises(runner.SweepInterrupted):  # killed again, now inside the final stage
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, resume=True, stop_after=("probe-final", 1))
    assert (out / "stages" / "probe-search.csv").exists() and not (out / "results.csv").exists()
    sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, resume=True)
    resumed, uninterrupted = pd.read_csv(out / "results.csv"), pd.read_csv(full_out / "results.csv")
    pd.testing.assert_frame_equal(resumed, uninterrupted)


def test_a_sweep_stopped_at_its_time_limit_resumes_elsewhere_to_identical_results(full_sweep, tmp_path, monkeypatch):
    """The time limit stops at a chunk boundary that is not a checkpoint interval's, and saves that state; the
    directory, moved as a fresh machine would receive it, resumes there to the uninterrupted results."""
    experiment, full_out, _ = full_sweep
    scale = dataclasses.replace(SCALE, checkpoint_every=3)  # no checkpoint of its own before chunk 3
    out = tmp_path / "limited"
    polls = iter(range(100))  # the 4th poll of the deadline (before compiling, then before chunks 1, 2, 3) says stop
    monkeypatch.setattr(runner, "past", lambda deadline, chunk_s: deadline is not None and next(polls) >= 3)
    with pytest.raises(runner.TimeLimitReached, match="after chunk 2 of 4"):
        sweep.run_sweeps([experiment], "tiny", out, scale=scale, progress=False, plot=False, time_budget=60.0)
    assert checkpoints.Checkpoints(out / "checkpoints" / "probe-search").steps() == [2]
    monkeypatch.undo()
    moved = tmp_path / "elsewhere"
    shutil.move(out, moved)
    sweep.run_sweeps([experiment], "tiny", moved, scale=scale, progress=False, plot=False, resume=True, time_budget=600.0)
    pd.testing.assert_frame_equal(pd.read_csv(moved / "results.csv"), pd.read_csv(full_out / "results.csv"))
    calls = json.loads((moved / "config.json").read_text())["stages"]["probe-search"]["calls"]
    assert [c["chunks"] for c in calls] == [[0, 2], [2, 4]] and all(c["device"]["platform"] == "cpu" for c in calls)


def test_a_time_limit_already_past_compiles_nothing_and_exits_75(experiment_file, tmp_path, monkeypatch, capsys):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled past the time limit")

    monkeypatch.setattr(programs, "program", no_compile)
    monkeypatch.setattr(runner, "past", lambda deadline, chunk_s: deadline is not None)
    out = tmp_path / "late"
    argv = ["sweep", str(experiment_file), "--scale", "tiny", "--out", str(out), "--no-progress", "--no-plot",
            "--time-budget", "5"]  # fmt: skip
    assert cli.main(argv) == cli.TIME_LIMIT_EXIT == 75
    said = capsys.readouterr().out
    assert "probe-search: not started, the time limit has passed" in said and "--resume" in said
    assert cli.main([*argv[:-1], "0"]) == 2  # a limit that is not positive is refused
    assert "--time-budget must be a positive number of seconds, got 0.0" in capsys.readouterr().err


def test_a_part_of_the_grid_gives_the_rows_the_whole_sweep_gives_its_configurations(full_sweep, tmp_path):
    experiment, full_out, full = full_sweep
    part = experiment.on_configs(["AuxPPO", "1"])  # a label and a position
    assert [c.label for c in part.configs] == ["DisPPO", "AuxPPO"] and part.subset == ("DisPPO", "AuxPPO")
    table = sweep.run_sweeps([part], "tiny", tmp_path / "part", scale=SCALE, progress=False, plot=False)[part.name]
    mine = full[full.config.isin(part.subset)].drop(columns="run").reset_index(drop=True)
    # A program of 4 runs and one of 12 are compiled apart, so their sums may round differently: the same values
    # to float32 rounding (approx_kl, a mean of differences of close log-probabilities, the most: 1e-5 relative).
    pd.testing.assert_frame_equal(table.drop(columns="run").reset_index(drop=True), mine, rtol=1e-4, atol=1e-7)
    marker = json.loads((tmp_path / "part" / "sweep.json").read_text())
    assert marker["configs"] == {"probe-discounted": ["DisPPO", "AuxPPO"]}
    assert "configs" not in json.loads((full_out / "sweep.json").read_text())  # a whole figure records none
    with pytest.raises(ValueError, match="differs in configs"):
        sweep.run_sweeps([experiment.on_configs(["0"])], "tiny", tmp_path / "part", scale=SCALE, progress=False,
                        resume=True)  # fmt: skip
    with pytest.raises(ValueError, match="no configuration 'PPO-X'; its configurations: 0: PPO, 1: DisPPO"):
        experiment.on_configs(["PPO-X"])


def test_a_sweep_begun_when_tables_held_float32_noise_resumes_to_the_values_as_given(full_sweep, tmp_path):
    # Before its floats read as given, a stage table held float32's widening (gamma 0.8999999761581421): such a
    # finished stage, read back on --resume, reads as the values given, like the stage computed after it.
    experiment, full_out, _ = full_sweep
    out = tmp_path / "before"
    with pytest.raises(runner.SweepInterrupted):
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, stop_after=("probe-final", 1))
    stage = out / "stages" / "probe-search.csv"
    old = pd.read_csv(stage)
    for name in plan.TRACED_FLOATS:
        old[name] = old[name].astype(np.float32).astype(np.float64)  # what `.item()` of a float32 gave
    assert (old.gamma_critic == np.float64(np.float32(0.9))).all() and not (old.gamma_critic == 0.9).any()
    old.to_csv(stage, index=False)
    sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, resume=True)
    resumed = pd.read_csv(out / "results.csv")
    assert (resumed.gamma_critic == 0.9).all() and (resumed.kl_threshold == 0.015).all()
    pd.testing.assert_frame_equal(resumed, pd.read_csv(full_out / "results.csv"), check_exact=True)


FIXTURES = Path(__file__).resolve().parent / "data"
KILLED_EXPERIMENT = textwrap.dedent(
    """
    from discount_jax.experiment import Config, Experiment

    EXPERIMENT = Experiment(name="probe-ppo", title="Probe, PPO", tasks=("probe",), tiny_tasks=("probe",),
                            configs=(Config.of("PPO", "ppo", gamma_critic=0.9),))
    """
)


def test_a_checkpoint_of_an_earlier_version_resumes_to_that_version_s_results(tmp_path, capsys, monkeypatch):
    # `probe-sweep-killed.tar.xz`: this experiment at SCALE, killed after the search's chunk 2 by the code as it
    # was before the hyper-parameters were declared in one place (its checkpoint after chunk 2, its sweep.json);
    # `-results.csv` that code's uninterrupted results. Its train state and identity must still resume there.
    path = tmp_path / "probe_ppo.py"
    path.write_text(KILLED_EXPERIMENT)
    out = tmp_path / "killed"
    out.mkdir()
    with tarfile.open(FIXTURES / "probe-sweep-killed.tar.xz") as archive:
        archive.extractall(out, filter="data")
    capsys.readouterr()
    table = sweep.run_sweeps([E.load_experiment(str(path))], "tiny", out, scale=SCALE, progress=False, plot=False,
                             resume=True)["probe-ppo"]  # fmt: skip
    assert "probe-search: resuming at chunk 3 of 4 (its checkpoint after chunk 2)" in capsys.readouterr().out
    before = pd.read_csv(FIXTURES / "probe-sweep-killed-results.csv")
    assert len(table) == len(before) == 3 * 4
    # Its last two chunks and final stage run here, whose code generation may round differently from the machine
    # that wrote the fixture (conftest): the same values to float32 rounding.
    pd.testing.assert_frame_equal(pd.read_csv(out / "results.csv"), before, rtol=1e-4, atol=1e-6)
    # `dj.run` drives the sweep's program: at the stage's chunk length, its run of the final stage's configuration,
    # learning rates and seed is the program the stage compiled (from the cache, compiled again by nothing), and
    # its values that stage's.
    final = table[table.stage == "final"]
    lr, ratio = final.lr_actor.iloc[0], final.critic_lr_ratio.iloc[0]
    monkeypatch.setattr(api, "PROGRESS_CHUNK", SCALE.chunk_iterations)
    compiled = len(programs.PROGRAMS)
    alone = dj.run("probe", seeds=[int(final.seed.iloc[0])], gamma_critic=0.9, lr_actor=lr, critic_lr_ratio=ratio,
                   total_steps=SCALE.total_steps, rollout_length=SCALE.rollout_length,
                   num_minibatches=SCALE.num_minibatches, epochs=SCALE.epochs)  # fmt: skip
    assert (alone.lr_actor == lr).all() and len(alone) == len(final) == 4 and len(programs.PROGRAMS) == compiled
    np.testing.assert_array_equal(alone[NUMERIC].to_numpy(np.float64), final[NUMERIC].to_numpy(np.float64))


def _tree(directory):
    """Every file under `directory` with its bytes: what a refusal must leave as it was."""
    return {str(f.relative_to(directory)): f.read_bytes() for f in sorted(directory.rglob("*")) if f.is_file()}


def test_an_unreadable_checkpoint_is_refused_before_compiling_and_the_previous_one_is_kept(
    full_sweep, tmp_path, monkeypatch, capsys
):
    experiment, full_out, _ = full_sweep
    out = tmp_path / "corrupt"
    with pytest.raises(runner.SweepInterrupted):  # checkpoints after chunks 1, 2 and 3; the two latest are kept
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, stop_after=("probe-search", 3))
    stage = out / "checkpoints" / "probe-search"
    assert sorted(p.name for p in stage.iterdir() if p.name.isdigit()) == ["2", "3"]
    data = max((f for f in (stage / "3").rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])  # a truncated array file
    before = _tree(out)

    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before the checkpoint was checked")

    monkeypatch.setattr(programs, "program", no_compile)
    with pytest.raises(checkpoints.CheckpointError) as refused:
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, resume=True)
    message = str(refused.value)
    assert "stage probe-search" in message and str(stage / "3") in message
    assert "delete that directory" in message and "after chunk 2" in message and "\n" not in message
    assert _tree(out) == before  # nothing else in the directory changed

    # The fix it names works: without checkpoint 3 the stage resumes from checkpoint 2, to the same results.
    monkeypatch.undo()
    shutil.rmtree(stage / "3")
    (stage / "4.orbax-checkpoint-tmp-1").mkdir()  # and a write cut short by a kill is discarded, said so
    capsys.readouterr()
    sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, resume=True)
    said = capsys.readouterr().out
    assert "discarding an unfinalised checkpoint (4.orbax-checkpoint-tmp-1" in said
    assert "probe-search: resuming at chunk 3 of 4" in said
    pd.testing.assert_frame_equal(pd.read_csv(out / "results.csv"), pd.read_csv(full_out / "results.csv"))


def test_a_resume_says_what_it_reuses_and_where_it_continues(full_sweep, tmp_path, capsys):
    experiment, _, _ = full_sweep
    out = tmp_path / "said"
    with pytest.raises(runner.SweepInterrupted):
        sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, stop_after=("probe-final", 2))
    assert checkpoints.describe_progress(out) == (f"safe in {out}: finished stages: probe-search; checkpoints: "
                                            "probe-final up to chunk 2")  # fmt: skip
    capsys.readouterr()
    sweep.run_sweeps([experiment], "tiny", out, scale=SCALE, progress=False, plot=False, resume=True)
    said = capsys.readouterr().out.splitlines()
    assert f"probe-search: done, read from {out / 'stages' / 'probe-search.csv'}" in said
    assert "probe-final: resuming at chunk 3 of 4 (its checkpoint after chunk 2)" in said
    assert checkpoints.describe_progress(tmp_path / "none") == f"nothing finished or checkpointed yet in {tmp_path / 'none'}"


def test_a_sweep_checkpointed_by_an_earlier_version_resumes_to_the_results_that_version_gave(tmp_path, capsys):
    # A probe sweep with a start pool, the flip and both TD-Ex branch modes, stopped after the final stage's
    # first chunk by the code of before `EnvState` held `EnvParams` and a `resets.Pool` (`resume_probe`): its
    # identity is this version's, its checkpoint restores leaf for leaf, and the resumed sweep ends at the
    # results that code gave uninterrupted (to the rounding of another host's code generation).
    with tarfile.open(Path(__file__).parent / "data" / "resume-probe.tar.xz") as archive:
        archive.extractall(tmp_path, filter="data")
    out = tmp_path / "sweep"
    sweep.run_sweeps([resume_probe.EXPERIMENT], "tiny", out, scale=resume_probe.SCALE, progress=False, plot=False,
                    resume=True)  # fmt: skip
    assert "probe-final: resuming at chunk 2 of 4 (its checkpoint after chunk 1)" in capsys.readouterr().out
    resumed = pd.read_csv(out / "results.csv")
    then = pd.read_csv(Path(__file__).parent / "data" / "resume-probe-results.csv")
    floats = [c for c in then.columns if then[c].dtype == np.float64 and c not in ("lr_actor", "critic_lr_ratio")]
    pd.testing.assert_frame_equal(resumed.drop(columns=floats), then.drop(columns=floats), check_exact=True)
    np.testing.assert_allclose(resumed[floats], then[floats], rtol=1e-5, atol=1e-6)
    assert (then.stage == "final").sum() == 6 * 4 and then.episodes_completed.max() > 0


def test_sharded_over_four_host_devices_equals_one_device(full_sweep, experiment_file, tmp_path):
    _, full_out, _ = full_sweep
    out = tmp_path / "sharded"
    script = textwrap.dedent(
        f"""
        import jax
        from discount_jax import experiment as E, sweep
        from discount_jax.envs import EnvConfig
        assert len(jax.devices()) == 4
        scale = E.{SCALE!r}  # its env's repr names EnvConfig
        sweep.run_sweeps([E.load_experiment({str(experiment_file)!r})], "tiny", {str(out)!r}, scale=scale,
                        progress=False, plot=False)
        """
    )
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()  # and the suite's
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, timeout=600)
    config = json.loads((out / "config.json").read_text())
    assert config["device"]["device_count"] == 4 and config["stages"]["probe-final"]["devices"] == 4
    sharded, single = pd.read_csv(out / "results.csv"), pd.read_csv(full_out / "results.csv")
    assert len(sharded) == len(single)  # the final stage's 6 runs were padded to 8 and trimmed back
    np.testing.assert_allclose(sharded[NUMERIC], single[NUMERIC], rtol=1e-5, atol=1e-6)


AGAIN_FILE = textwrap.dedent(
    """
    from discount_jax.experiment import Config, Experiment

    # Another figure that shares PPO's runs with probe-discounted but chooses by the undiscounted return.
    EXPERIMENT = Experiment(
        name="probe-again",
        title="Probe, PPO again",
        tasks=("probe",),
        tiny_tasks=("probe",),
        configs=(Config.of("PPO again", "ppo", gamma_critic=0.9, gamma=0.9, flip_gamma=0.9),),
        flips=(False, True),
    )
    """
)


def test_merged_sweep_runs_shared_runs_once_and_gives_each_experiment_its_own_results(
    full_sweep, experiment_file, tmp_path, monkeypatch
):
    discounted, full_out, _ = full_sweep
    (tmp_path / "again.py").write_text(AGAIN_FILE)
    again = E.load_experiment(str(tmp_path / "again.py"))
    out = tmp_path / "merged"
    tables = sweep.run_sweeps([discounted, again], "tiny", out, scale=SCALE, progress=False, plot=False)
    alone = sweep.run_sweeps([again], "tiny", tmp_path / "alone", scale=SCALE, progress=False, plot=False)["probe-again"]
    stages = json.loads((out / "probe-again" / "config.json").read_text())["stages"]
    assert stages["probe-search-h0-n0-flip"]["runs"] == 12  # probe-again's 4 search runs are probe-discounted's
    for merged, separate in [(out / "probe-discounted", full_out), (out / "probe-again", tmp_path / "alone")]:
        mine, theirs = pd.read_csv(merged / "results.csv"), pd.read_csv(separate / "results.csv")
        labels = [c for c in theirs.columns if c not in NUMERIC and theirs[c].dtype == object]
        pd.testing.assert_frame_equal(mine[labels], theirs[labels])
        np.testing.assert_allclose(mine[NUMERIC], theirs[NUMERIC], rtol=1e-5, atol=1e-6)
        pd.testing.assert_frame_equal(pd.read_csv(merged / "chosen_lr.csv"), pd.read_csv(separate / "chosen_lr.csv"))
    assert set(tables) == {"probe-discounted", "probe-again"} and len(tables["probe-again"]) == len(alone)
    config = json.loads((out / "probe-discounted" / "config.json").read_text())
    assert config["experiment"] == "probe-discounted" and config["merged_with"] == ["probe-again"]
    with pytest.raises(FileExistsError, match="--resume"):
        sweep.run_sweeps([discounted, again], "tiny", out, scale=SCALE, progress=False, plot=False)
    killed = tmp_path / "killed"
    with pytest.raises(runner.SweepInterrupted):  # a merged program is named by its shapes
        sweep.run_sweeps([discounted, again], "tiny", killed, scale=SCALE, progress=False, plot=False,
                         stop_after=("probe-final-h0-n0-flip", 1))  # fmt: skip
    sweep.run_sweeps([discounted, again], "tiny", killed, scale=SCALE, progress=False, plot=False, resume=True)
    for name in tables:
        pd.testing.assert_frame_equal(pd.read_csv(killed / name / "results.csv"), pd.read_csv(out / name / "results.csv"))
    with pytest.raises(ValueError, match="distinct experiments"):
        sweep.run_sweeps([again, again], "tiny", tmp_path / "twice", scale=SCALE, progress=False)
    # The command line: a comma-separated list is a merged sweep (its programs are compiled already).
    monkeypatch.setitem(E.SCALES, "tiny", SCALE)
    argv = ["sweep", f"{experiment_file},{tmp_path / 'again.py'}", "--scale", "tiny", "--out", str(tmp_path / "cli"),
            "--no-progress", "--no-plot"]  # fmt: skip
    assert cli.main(argv) == 0
    for name in tables:
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "cli" / name / "results.csv"),
                                      pd.read_csv(out / name / "results.csv"))  # fmt: skip


def test_merge_plans_groups_the_paper_by_shapes_and_keeps_each_shared_run_once():
    paper = E.SCALES["paper"]
    names = ["ppo-gamma", "td-vs-mc", "ppo-td-gamma", "aux", "aux-episode-length", "td-ex-1"]
    plans = {n: plan.plan_stage(E.load_experiment(n), paper, "ant", "search") for n in names}
    groups = merge.by_shapes(plans)
    # The flip is a traced hyper-parameter, not a shape: aux's flipped runs share ppo-gamma's program.
    assert [sorted(g) for g in groups.values()] == [
        ["aux", "aux-episode-length", "ppo-gamma", "ppo-td-gamma", "td-vs-mc"], ["td-ex-1"]
    ]  # fmt: skip
    merged, where = merge.merge_plans(groups[plans["ppo-gamma"].static])
    # td-vs-mc's 60 runs are PPO's and PPO-TD's at gamma_C = 1; aux-episode-length's are aux's on ant; and
    # aux's unflipped PPO at gamma in {0.95, ..., 0.995} (gamma_C = gamma) is ppo-gamma's PPO at that gamma_C.
    assert len(merged.runs) == 150 + 150 + 1080 - 4 * 10 * 3 and merge.flips(merged.hparams)
    assert not merge.flips(plans["ppo-gamma"].hparams)
    aux_ppo = (plans["aux"].runs.config == "PPO γ=0.99") & ~plans["aux"].runs.flip
    assert set(merged.runs.config[where["aux"][aux_ppo]]) == {"PPO γC=0.99"}
    mc, td = (plans["td-vs-mc"].runs.config == label for label in ("PPO γC=1", "PPO-TD γC=1"))
    assert set(merged.runs.config[where["td-vs-mc"][mc]]) == {"PPO γC=1.0"}  # ppo-gamma's label, first seen
    assert set(where["td-vs-mc"][td]) <= set(where["ppo-td-gamma"])
    for name in ("ppo-gamma", "td-vs-mc"):  # every run keeps its seed and learning rates
        mine, there = plans[name].runs, merged.runs.iloc[where[name]]
        for column in ("seed", "lr_actor", "critic_lr_ratio", "flip"):
            np.testing.assert_array_equal(mine[column].to_numpy(), there[column].to_numpy())
    aux, _ = merge.merge_plans({n: plans[n] for n in ("aux", "aux-episode-length")})
    assert len(aux.runs) == len(plans["aux"].runs)  # aux-episode-length is aux on ant
    with pytest.raises(ValueError, match="cannot share a program"):
        merge.merge_plans({"ppo-gamma": plans["ppo-gamma"], "td-ex-1": plans["td-ex-1"]})
    assert len(cli.experiments_named("all")) == 10 and len(cli.experiments_named("aux, td-vs-mc")) == 2
    with pytest.raises(ValueError, match="no experiment in ','"):
        cli.experiments_named(",")


def test_refuses_to_overwrite_an_existing_output_directory(experiment_file, tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "results.csv").write_text("precious\n")
    argv = ["sweep", str(experiment_file), "--scale", "tiny", "--out", str(out), "--no-progress"]
    assert cli.main(argv) == 2
    assert (out / "results.csv").read_text() == "precious\n"
    with pytest.raises(ValueError, match="resume.*force"):
        sweep.run_sweeps([E.load_experiment(str(experiment_file))], "tiny", out, scale=SCALE, resume=True, force=True)


def test_learning_rate_choice_ignores_diverged_runs():
    rows = []
    for lr, score, diverged in [(1e-3, 5.0, False), (1e-3, 7.0, False), (2e-3, 100.0, True), (2e-3, 1.0, False)]:
        rows.append(dict(config="c", flip=False, lr_actor=lr, critic_lr_ratio=3.0, iteration=4,
                         selection_return=score, diverged=diverged))  # fmt: skip
    chosen = selection.choose_learning_rates(pd.DataFrame(rows), "selection_return")
    assert chosen.lr_actor.tolist() == [1e-3] and chosen.search_selection_return.tolist() == [6.0]


def test_every_paper_experiment_is_defined_and_valid():
    names = E.available_experiments()
    assert set(E.paper_experiments()) == set(names) - {"td-ex-1-reference", "td-ex-0.99-reference", "actor-weightings",
                                                       "aux-reference-flip"}  # fmt: skip
    assert set(names) == {"ppo-gamma", "td-vs-mc", "ppo-td-gamma", "td-ex-0.99", "td-ex-0.995", "td-ex-1",
                          "fhtd-p1", "fhtd-p2", "aux", "aux-episode-length",  # the paper's figures
                          "td-ex-1-reference", "td-ex-0.99-reference", "actor-weightings",  # and the reference's
                          "aux-reference-flip"}  # fmt: skip
    for name in names:
        experiment = E.load_experiment(name)
        for scale in E.SCALES:
            for task in experiment.tasks_at(scale):
                static = plan.static_for(experiment, E.SCALES[scale], task)
                assert static.num_iterations >= 1
    fhtd = plan.static_for(E.load_experiment("fhtd-p2"), E.SCALES["paper"], "ant")
    assert fhtd.h_max == 1024 and fhtd.num_iterations == 977  # 977 * 2048 = 2,000,896 >= 2e6 steps
    assert E.PAPER_STEPS == dj.StaticConfig().total_steps == inspect.signature(dj.run).parameters["total_steps"].default
    assert plan.static_for(E.load_experiment("td-ex-1"), E.SCALES["paper"], "ant").n_max == 4
    with pytest.raises(ValueError, match="unknown experiment 'nope'"):
        E.load_experiment("nope")
    with pytest.raises(ValueError, match="unknown scale 'huge'"):
        E.get_scale("huge")


def test_opt_in_protocol_and_physics_options_keep_the_transitions_per_iteration():
    paper = E.SCALES["paper"]
    scale = E.with_options(paper, envs_per_run=8, mjx_solver=(4, 4), mjx_linesearch_chunk=8)
    static = plan.static_for(E.load_experiment("ppo-gamma"), scale, "halfcheetah")
    assert (static.num_envs, static.rollout_length, static.batch_size) == (8, 256, 2048)
    assert static.num_iterations == 977 and static.env.mjx_solver == (4, 4) and static.minibatch_size == 64
    assert static.env.mjx_linesearch_chunk == 8
    assert E.with_options(paper) == paper  # both off by default
    assert hash(plan.static_for(E.load_experiment("ppo-gamma"), E.with_options(paper, mjx_solver=[4, 4]), "ant"))
    with pytest.raises(ValueError, match="must divide the rollout length 2048"):
        E.with_options(paper, envs_per_run=3)
    with pytest.raises(ValueError, match="envs_per_run must be an integer >= 1"):
        E.with_options(paper, envs_per_run=0)


def test_checkpoints_round_trip_zero_size_leaves(tmp_path):
    # MJX states hold zero-size arrays (e.g. `act`), which orbax refuses to save.
    payload = {"state": {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "act": np.zeros((2, 0), np.float32)},
               "metrics": {"episode_return": np.array([[1.0, np.nan]])}}  # fmt: skip
    saved = checkpoints.Checkpoints(tmp_path / "ckpt")
    saved.save(3, payload)
    template = jax.tree.map(np.zeros_like, payload)
    restored = saved.restore(saved.latest(), template)
    saved.close()
    assert saved.latest() == 3 and restored["state"]["act"].shape == (2, 0)
    np.testing.assert_array_equal(restored["state"]["w"], payload["state"]["w"])
    np.testing.assert_array_equal(restored["metrics"]["episode_return"], payload["metrics"]["episode_return"])


def test_python_dash_m_is_the_command_with_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "discount_jax", "--help"], capture_output=True, text=True, check=True)
    for command in ("train", "sweep", "plot", "mrp", "report", "compact"):
        assert command in out.stdout


def test_no_library_module_imports_the_command_line_and_no_imports_form_a_cycle():
    import ast
    import pathlib

    package = pathlib.Path(sweep.__file__).parent

    def name(path):  # "cli", "envs" (the subpackage's __init__), "envs.core"; the package's own is "__init__"
        parts = path.relative_to(package).with_suffix("").parts
        return ".".join(parts[:-1] if parts[-1] == "__init__" and len(parts) > 1 else parts)

    modules = {name(path): path for path in package.rglob("*.py")}
    imports = {}
    for module, path in modules.items():  # every import, the lazy ones inside functions too
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "discount_jax":
                base = node.module.partition(".")[2]  # "" for the package itself
                for alias in node.names:  # a submodule by name, else a name of the module imported from
                    sub = f"{base}.{alias.name}" if base else alias.name
                    found.add(sub if sub in modules else base)
        imports[module] = found - {module, ""}
    assert {"envs", "envs.config", "envs.core", "cli"} <= set(imports) and "envs.config" in imports["envs"]
    assert sorted(m for m, found in imports.items() if "cli" in found) == ["__main__"]

    def reaches(start, module, seen):
        return any(d == module or (d not in seen and reaches(d, module, seen | {d})) for d in imports.get(start, ()))

    assert [m for m in imports if reaches(m, m, {m})] == []


def test_resume_accepts_a_sweep_begun_before_an_option_existed_and_names_what_differs(tmp_path):
    tiny = E.SCALES["tiny"]
    identity = {"experiment": "ppo-gamma", "scale": "tiny", "scale_values": tiny.values()}
    older = json.loads(json.dumps(identity))
    del older["scale_values"]["mjx_solver"]  # written before the option existed: its default
    (tmp_path / "sweep.json").write_text(json.dumps(older))
    resume.prepare(tmp_path, identity, resume=True, force=False)
    assert json.loads((tmp_path / "sweep.json").read_text()) == json.loads(json.dumps(identity))
    # The line-search chunk computes the same values: a sweep may resume with another.
    same = {**identity, "scale_values": E.with_options(tiny, mjx_linesearch_chunk=0).values()}
    resume.prepare(tmp_path, same, resume=True, force=False)
    changed = {**identity, "scale_values": E.with_options(tiny, mjx_solver=(4, 4)).values()}
    with pytest.raises(ValueError, match="differs in mjx_solver"):
        resume.prepare(tmp_path, changed, resume=True, force=False)
    with pytest.raises(ValueError, match="differs in experiment"):
        resume.prepare(tmp_path, {**identity, "experiment": "aux"}, resume=True, force=False)
    # A start pool gives the same values but another env state (its checkpoints differ): no resume across it.
    pooled = {**identity, "scale_values": E.with_options(tiny, start_pool=8).values()}
    with pytest.raises(ValueError, match="differs in start_pool"):
        resume.prepare(tmp_path, pooled, resume=True, force=False)
    # A marker from before the pool became the default (start_pool absent: it had none) resumes with
    # --start-pool 0 only; the default (None, 8 on the MuJoCo tasks) is refused.
    no_pool = {**identity, "scale_values": E.with_options(tiny, start_pool=0).values()}
    before = json.loads(json.dumps(no_pool))
    del before["scale_values"]["start_pool"]
    (tmp_path / "sweep.json").write_text(json.dumps(before))
    resume.prepare(tmp_path, no_pool, resume=True, force=False)
    (tmp_path / "sweep.json").write_text(json.dumps(before))
    with pytest.raises(ValueError, match="differs in start_pool"):
        resume.prepare(tmp_path, identity, resume=True, force=False)
    # The identity holds the pool as it resolves for the sweep's tasks (halfcheetah at tiny): the default
    # and an explicit --start-pool 8 are the same sweep, --start-pool 0 is another.
    ppo_gamma = [E.load_experiment("ppo-gamma")]
    default, eight, none = (resume.identity(ppo_gamma, "tiny", E.with_options(tiny, start_pool=p)) for p in (None, 8, 0))
    assert default == eight and default["scale_values"]["start_pool"] == 8 and none["scale_values"]["start_pool"] == 0
    (tmp_path / "sweep.json").write_text(json.dumps(default))
    resume.prepare(tmp_path, eight, resume=True, force=False)
    with pytest.raises(ValueError, match="differs in start_pool"):
        resume.prepare(tmp_path, none, resume=True, force=False)
    # A sweep begun when start states were drawn otherwise has other values (and checkpoints): it cannot resume.
    now = resume.identity(ppo_gamma, "tiny", tiny)
    assert now["env_starts"] == envs.START_SCHEME
    (tmp_path / "sweep.json").write_text(json.dumps({k: v for k, v in now.items() if k != "env_starts"}))
    with pytest.raises(ValueError, match="differs in env_starts"):
        resume.prepare(tmp_path, now, resume=True, force=False)


def test_resume_compares_an_identity_of_the_format_exactly_and_refuses_another_format(tmp_path):
    tiny, ppo_gamma = E.SCALES["tiny"], [E.load_experiment("ppo-gamma")]
    now = resume.identity(ppo_gamma, "tiny", tiny)
    assert now["format"] == resume.FORMAT
    marker = tmp_path / "sweep.json"
    marker.write_text(json.dumps(now))
    resume.prepare(tmp_path, now, resume=True, force=False)
    chunk = resume.identity(ppo_gamma, "tiny", E.with_options(tiny, mjx_linesearch_chunk=0))  # the same values
    resume.prepare(tmp_path, chunk, resume=True, force=False)
    # An identity of the format records every option: one absent from it differs (it is not taken as its default).
    missing = json.loads(json.dumps(now))
    del missing["scale_values"]["mjx_impl"]
    marker.write_text(json.dumps(missing))
    with pytest.raises(ValueError, match="differs in mjx_impl"):
        resume.prepare(tmp_path, now, resume=True, force=False)
    # Another format is refused, saying which and what to do, and the marker is left as it was.
    other = json.dumps({**now, "format": resume.FORMAT + 1})
    marker.write_text(other)
    with pytest.raises(ValueError, match=f"holds a sweep of format {resume.FORMAT + 1} .* does not read .*writes "
                                         f"format {resume.FORMAT}.*version that began it.*start anew"):  # fmt: skip
        resume.prepare(tmp_path, now, resume=True, force=False)
    assert marker.read_text() == other
    # A sweep begun before the format (no `format`, no `tasks`, an option it predates) resumes, and its marker
    # is rewritten in the current format.
    unversioned = {k: v for k, v in json.loads(json.dumps(now)).items() if k not in ("format", "tasks")}
    del unversioned["scale_values"]["mjx_impl"]
    marker.write_text(json.dumps(unversioned))
    resume.prepare(tmp_path, now, resume=True, force=False)
    assert json.loads(marker.read_text()) == json.loads(json.dumps(now))


def test_a_warp_sweep_program_is_sized_for_its_runs_on_one_device_only():
    from discount_jax import config as cfg

    scale = E.with_options(E.get_scale("tiny"), mjx_impl="warp")
    assert scale.env.mjx_impl == "warp" and E.with_options(scale).env.mjx_impl == "warp"  # None keeps it
    static = cfg.StaticConfig(task="halfcheetah", n_max=4, **scale.static_options())
    sized = programs.program_static(static, 12, 1)
    assert (sized.warp_runs, sized.warp_worlds) == (12, 12 * 4)  # runs x envs x TD-Ex successors
    jax_static = cfg.StaticConfig(task="halfcheetah", **E.get_scale("tiny").static_options())
    assert programs.program_static(jax_static, 12, 4) is jax_static
    with pytest.raises(ValueError, match="warp' sweeps run on one device .* this process sees 4"):
        programs.program_static(static, 12, 4)


def test_the_fast_scale_is_the_paper_protocol_with_16_envs_per_run():
    fast, paper = E.SCALES["fast"], E.SCALES["paper"]
    assert fast == dataclasses.replace(E.with_options(paper, envs_per_run=16), checkpoint_every=fast.checkpoint_every)
    static = plan.static_for(E.load_experiment("ppo-gamma"), fast, "halfcheetah")
    assert (static.num_envs, static.rollout_length, static.batch_size, static.num_iterations) == (16, 128, 2048, 977)
    assert (fast.seeds, fast.search_seeds, fast.lr_grid) == (30, 3, E.PAPER_LR_GRID)
    assert "16 envs per run" in E.NOT_PAPER_PROTOCOL["fast"] and "paper" not in E.NOT_PAPER_PROTOCOL


def test_tasks_restrict_the_experiments_and_a_sweep_resumes_only_with_the_same_tasks(tmp_path):
    both = cli.experiments_named("ppo-gamma,aux")
    kept = cli.on_tasks(both, ("ant",), "paper")
    assert [(e.name, e.tasks_at("paper")) for e in kept] == [("ppo-gamma", ("ant",)), ("aux", ("ant",))]
    assert [e.name for e in cli.on_tasks(both, ("hopper",), "paper")] == ["ppo-gamma"]  # aux has no hopper
    with pytest.raises(ValueError, match="unknown task 'cheetah'"):
        cli.on_tasks(both, ("cheetah",), "paper")
    with pytest.raises(ValueError, match="no experiment runs any of them at this scale"):
        cli.on_tasks(both, ("hopper",), "tiny")
    out = tmp_path / "s"
    first = resume.identity(cli.on_tasks(both, ("ant",), "paper"), "paper", E.SCALES["paper"])
    assert first["tasks"] == ["ant"]
    resume.prepare(out, first, resume=False, force=False)
    other = resume.identity(cli.on_tasks(both, ("ant", "halfcheetah"), "paper"), "paper", E.SCALES["paper"])
    with pytest.raises(ValueError, match="differs in tasks"):
        resume.prepare(out, other, resume=True, force=False)
    resume.prepare(out, first, resume=True, force=False)


@pytest.mark.parametrize("make", ["missing", "empty", "other files"])
def test_resume_refuses_a_directory_that_holds_no_sweep(tmp_path, make):
    out = tmp_path / "typo"
    if make != "missing":
        out.mkdir()
    if make == "other files":
        (out / "notes.txt").write_text("mine\n")
    identity = resume.identity(cli.experiments_named("ppo-gamma"), "tiny", E.SCALES["tiny"])
    what = "does not exist" if make == "missing" else "holds no sweep"
    with pytest.raises(ValueError, match=f"--resume: .*typo {what}.*nothing to resume"):
        resume.prepare(out, identity, resume=True, force=False)
    assert out.exists() == (make != "missing") and not (out / "sweep.json").exists()
