"""The command as a new user meets it: its output formats and directories checked before any work, nothing left
half-made, a train directory plotted, the values a user gave read back as given, the compilation cache, the compile's
elapsed time, and the third-party noise it keeps off the terminal (and only that)."""

import errno
import inspect
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time

import jax
import pandas as pd
import pytest

import discount_jax as dj
from discount_jax import api, cli, mrp, plots, programs, progress, quiet, report, results
from discount_jax import config as cfg

PROBE_TRAIN = ["train", "--task", "probe", "--seeds", "2", "--total-steps", "128", "--rollout-length", "64",
               "--num-minibatches", "4", "--epochs", "1", "--gamma-critic", "0.99", "--no-progress"]  # fmt: skip


def run_cli(argv, capsys):
    capsys.readouterr()
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


def no_work(what):
    def refuse(*args, **kwargs):
        raise AssertionError(f"{what} ran before its output was checked")

    return refuse


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    assert cli.main([*PROBE_TRAIN, "--out", str(out)]) == 0
    return out


# ---------------------------------------------------------------- checked before any work


def test_parquet_without_its_engine_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    for engine in ("pyarrow", "fastparquet"):
        monkeypatch.setitem(sys.modules, engine, None)  # `import pyarrow` raises ImportError
    monkeypatch.setattr(api, "run", no_work("training"))
    out = tmp_path / "run"
    code, err = run_cli([*PROBE_TRAIN, "--format", "parquet", "--out", out], capsys)
    assert code == 2 and err == ("discount-jax train: error: writing results.parquet needs pyarrow, which is not "
                                 "installed: pip install pyarrow (or 'discount-jax[parquet]'), or write CSV")
    assert not out.exists()


def read_only(monkeypatch, directory):
    """The file system refuses every new file in `directory`, as a read-only one does (the tests may run as root,
    whom a directory's mode does not stop)."""
    make = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and os.path.samefile(dir, directory):
            raise OSError(errno.EROFS, "Read-only file system", os.path.join(dir, "x"))
        return make(*args, dir=dir, **kwargs)

    monkeypatch.setattr(results.tempfile, "mkstemp", mkstemp)


def test_an_unwritable_out_is_found_before_any_command_compiles(tmp_path, monkeypatch, capsys):
    source = tmp_path / "results" / "mrp"
    source.mkdir(parents=True)
    pd.DataFrame({c: [0.5] for c in mrp.COLUMNS}).to_csv(source / "mrp.csv", index=False)
    (source / "config.json").write_text("{}")
    experiment = tmp_path / "probe_one.py"
    experiment.write_text(textwrap.dedent("""
        from discount_jax.experiment import Config, Experiment
        EXPERIMENT = Experiment(name="probe-one", title="t", tasks=("probe",), tiny_tasks=("probe",),
                                configs=(Config.of("PPO", "ppo"),), metric="episode_return",
                                selection="selection_return")
    """))  # fmt: skip
    for name, what in (("run", "training"), ("build_report", "the report")):
        monkeypatch.setattr(api if name == "run" else report, name, no_work(what))
    monkeypatch.setattr(programs, "program", no_work("a sweep's compile"))
    monkeypatch.setattr(mrp, "run_mrp", no_work("the MRP"))
    out = tmp_path / "read-only"
    out.mkdir()  # an existing empty directory: it passes the check for earlier results
    read_only(monkeypatch, out)
    for argv in ([*PROBE_TRAIN, "--out", out], ["sweep", experiment, "--out", out], ["mrp", "--out", out],
                 ["report", tmp_path / "results", "--out", out], ["compact", tmp_path / "results", out]):  # fmt: skip
        code, err = run_cli(argv, capsys)
        assert code == 2 and err == f"discount-jax {argv[0]}: error: {out}: Read-only file system", argv
        assert list(out.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="a directory's mode does not stop root")
def test_a_read_only_directory_is_refused_before_training(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(api, "run", no_work("training"))
    out = tmp_path / "locked"
    out.mkdir(mode=0o555)
    code, err = run_cli([*PROBE_TRAIN, "--out", out], capsys)
    assert code == 2 and err == f"discount-jax train: error: {out}: Permission denied"


@pytest.mark.parametrize("fails_from", [1, 3])  # the probe's own write; claims.csv written, differences.csv refused
def test_a_full_disk_names_the_path_and_leaves_no_half_made_report(fails_from, tmp_path, monkeypatch, capsys):
    root = tmp_path / "results"
    (root / "mrp").mkdir(parents=True)
    rows = [dict(alpha=a, gamma=g, re_mean=g, re_std=0.1, nre_mean=g / 2, nre_std=0.05, trials=10_000)
            for a in (0.4, 0.9) for g in (0.8, 0.9, 1.0)]  # fmt: skip
    pd.DataFrame(rows).to_csv(root / "mrp" / "mrp.csv", index=False)
    (root / "mrp" / "config.json").write_text(json.dumps({"experiment": "mrp_state_aliasing", "trials": 10_000}))
    calls, sync = [], os.fsync

    def fsync(fd):
        calls.append(fd)
        if len(calls) >= fails_from:
            raise OSError(errno.ENOSPC, "No space left on device")  # as the kernel says it: no file named
        sync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    code, err = run_cli(["report", root, "--no-figures", "--bootstrap-reps", "100"], capsys)
    refused = root / "report" / ("differences.csv" if fails_from == 3 else "")
    assert code == 2 and err == f"discount-jax report: error: {str(refused).rstrip('/')}: No space left on device"
    assert not (root / "report").exists()  # nothing half-made


def test_help_says_the_default_total_steps_are_the_paper_s_hours_on_a_cpu():
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    text = " ".join(train.format_help().split())
    assert "the default is the paper's 2,000,896" in text and "hours on a CPU" in text


def _train_parser():
    return cli.build_parser()._subparsers._group_actions[0].choices["train"]


def test_every_keyword_dj_run_takes_is_a_flag_of_train():
    # dj.run's own keywords, the declared hyper-parameters, StaticConfig's fields and the env's: each is a flag of
    # `train` with the keyword as its dest (`flip`: --flip, at the paper's t0), except the sizes `dj.run` derives
    # from the run unless told otherwise (declared `derived`) and warp's world count (StaticConfig refuses it).
    keywords = {n for n in inspect.signature(dj.run).parameters if n != "options"}
    keywords |= {*cfg.HPARAM_KWARGS, *api.STATIC_FIELDS}
    derived = {name for name, field in cfg.SIZE_FIELDS.items() if field.metadata["derived"]}
    assert derived == {"h_max", "n_max", "warp_runs"}
    dests = {action.dest for action in _train_parser()._actions} | {"progress"}  # --no-progress
    assert "no_progress" in dests and {"gae_lambda", "kl_threshold", "clip_epsilon"} <= dests
    assert sorted(keywords - derived - {"warp_worlds"} - dests) == []


# A valid value other than the default for every declared hyper-parameter and size: a new one needs its own here.
FLAG_VALUES = {
    "gamma_actor": 0.5, "gamma_critic": 0.9, "gamma": 0.8, "horizon": 3, "fhtd_param": 2, "n_extra": 2,
    "lr_actor": 1e-3, "critic_lr_ratio": 1.0, "flip_t0": 7, "td_ex_branch": "reference", "actor_weighting": "log_linear",
    "gae_lambda": 0.9, "kl_threshold": 0.02, "clip_epsilon": 0.1, "rollout_length": 64, "num_envs": 2, "epochs": 3,
    "num_minibatches": 4, "hidden_sizes": (8, 4), "episode_window": 20, "metric_window": 5,
}  # fmt: skip


def test_each_train_flag_reaches_dj_run_as_its_keyword():
    declared = {*cfg.HPARAM_KWARGS, *(n for n, f in cfg.SIZE_FIELDS.items() if not f.metadata["derived"])}
    assert set(FLAG_VALUES) == declared
    parser = _train_parser()
    defaults = {**cfg.HPARAM_DEFAULTS, **{n: f.default for n, f in cfg.SIZE_FIELDS.items()}}
    for name, value in FLAG_VALUES.items():
        text = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
        args = parser.parse_args(["--task", "probe", "--out", "x", cli.flag(name), text])
        run = cli.train_run(args)
        assert run[name] == value, name
        assert parser.get_default(name) == defaults[name]
    run = cli.train_run(parser.parse_args(["--task", "probe", "--out", "x", "--time-limit", "9",
                                           "--task-kwargs", "length=8", "--flip", "--gamma", "0.9"]))  # fmt: skip
    assert run["time_limit"] == 9 and run["task_kwargs"] == (("length", 8),) and run["flip_t0"] == dj.flip_step(0.9)
    # The flags' values as `dj.run` takes them make a valid run (its hyper-parameters as the table reads them).
    static, hp, _ = api.resolve_run("probe", **cli.train_run(parser.parse_args(
        ["--task", "probe", "--out", "x", "--algorithm", "ppo_td_ex", "--n-extra", "2", "--gae-lambda", "0.9",
         "--kl-threshold", "0.02", "--clip-epsilon", "0.1", "--total-steps", "2048"])))  # fmt: skip
    row = cfg.hparams_table(hp)[0]
    assert (row["gae_lambda"], row["kl_threshold"], row["clip_epsilon"], static.n_max) == (0.9, 0.02, 0.1, 2)


# ---------------------------------------------------------------- what a train directory holds


def test_train_records_and_tables_the_values_as_given(trained, capsys):
    hparams = json.loads((trained / "config.json").read_text())["hparams"]
    assert {k: hparams[k] for k in ("gamma_critic", "gamma", "lr_actor", "kl_threshold", "clip_epsilon")} == {
        "gamma_critic": 0.99, "gamma": 0.99, "lr_actor": 0.0003, "kl_threshold": 0.015, "clip_epsilon": 0.2}
    table = pd.read_csv(trained / "results.csv")
    assert len(table) == 4 and len(table[(table.gamma_critic == 0.99) & (table.kl_threshold == 0.015)]) == 4
    code, err = run_cli([*PROBE_TRAIN, "--gamma-actor", "-0.1", "--out", trained.parent / "bad"], capsys)
    assert code == 2 and err == "discount-jax train: error: gamma_actor = -0.1 is not allowed: a number in [0, 1]"


def test_plot_draws_a_train_directory(trained, capsys):
    code, err = run_cli(["plot", trained], capsys)
    assert code == 0, err
    assert (trained / "plots" / "probe-ppo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table, config = plots.train_as_experiment(*plots.read_results(trained))
    assert set(table.config) == {"ppo, γ_C = 0.99, γ_A = 1"} and not table.flip.any() and set(table.stage) == {"final"}
    assert config["experiment"] == "probe-ppo" and config["metric"] == "episode_return"


# ---------------------------------------------------------------- the compilation cache


@pytest.fixture
def compilation_cache():
    """Restores JAX's cache settings after a test that turns the cache on (`cli.use_compilation_cache`)."""
    from jax._src import compilation_cache as cache

    keep = {name: getattr(jax.config, name) for name in ("jax_compilation_cache_dir", "jax_enable_compilation_cache",
                                                         "jax_persistent_cache_min_compile_time_secs")}  # fmt: skip
    cache.reset_cache()
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the probe compiles in a second or two
    yield
    for name, value in keep.items():
        jax.config.update(name, value)
    cache.reset_cache()


def test_a_program_from_the_compilation_cache_gives_the_results_of_its_compile(tmp_path, monkeypatch,
                                                                                 compilation_cache):  # fmt: skip
    events = []
    listener = lambda event, **kwargs: events.append(event)  # noqa: E731
    jax.monitoring.register_event_listener(listener)
    monkeypatch.delenv(cli.CACHE_ENV)  # as a user's shell: the command's default then, here a directory of the test's
    try:
        tables = []
        for run in ("compiled", "loaded"):
            jax.clear_caches()  # no program kept in memory: the second run finds it on disk or compiles it
            events.clear()
            out = tmp_path / run
            assert cli.main([*PROBE_TRAIN, "--out", str(out), "--compilation-cache", str(tmp_path / "cache")]) == 0
            tables.append((out / "results.csv").read_bytes())
            hits = events.count("/jax/compilation_cache/cache_hits")
            assert (hits == 0) if run == "compiled" else (hits >= 1), (run, hits)
        assert tables[0] == tables[1]
        assert any((tmp_path / "cache").iterdir())
    finally:
        jax.monitoring.unregister_event_listener(listener)
    assert cli.use_compilation_cache(tmp_path / "elsewhere", off=True) is None
    assert not jax.config.jax_enable_compilation_cache


def test_the_cache_directory_is_the_user_s_unless_told_otherwise(tmp_path, monkeypatch, compilation_cache):
    monkeypatch.delenv(cli.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cli.default_cache_dir() == tmp_path / "xdg" / "discount-jax" / "jax"
    assert cli.use_compilation_cache(None) == str(tmp_path / "xdg" / "discount-jax" / "jax")
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xdg" / "discount-jax" / "jax")
    monkeypatch.setenv(cli.CACHE_ENV, "")  # JAX's own variable, set: it decides (empty: none)
    assert cli.use_compilation_cache(None) is None
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli.use_compilation_cache(blocker / "cache") is None  # cannot be made: the command compiles without one


# ---------------------------------------------------------------- what a compile says


def test_a_long_compile_says_it_is_still_compiling_and_how_long_it_took(monkeypatch, capsys):
    monkeypatch.setattr(progress, "FIRST_NOTE_S", 0.05)
    with progress.compiling("compiling probe-search: 2 runs...", "probe-search", tick_s=0.01):
        time.sleep(0.3)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "compiling probe-search: 2 runs..."
    assert lines[1].startswith("probe-search: still compiling after 0 s") and len(lines) >= 4  # 0.05, 0.1, 0.2 s
    assert lines[-1].startswith("compiled probe-search in 0.") and lines[-1].endswith(" s")
    with pytest.raises(KeyboardInterrupt):
        with progress.compiling("compiling x...", "x"):
            raise KeyboardInterrupt
    assert capsys.readouterr().out == "compiling x...\n"  # a stopped compile is not said to have compiled


# ---------------------------------------------------------------- noise kept off the terminal, and only that

NOISY = textwrap.dedent(
    r'''
    import os, sys, warnings
    import mujoco
    from brax.io import mjcf
    from discount_jax import cli, quiet

    def noisy(args):
        mjcf.loads('<mujoco><compiler settotalmass="2"/><worldbody><body><joint type="hinge"/>'
                   '<geom size="0.1" mass="1"/></body></worldbody></mujoco>')  # MuJoCo's and Brax's notices
        model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="hinge"/>'
                                               '<geom size="0.1"/></body></worldbody></mujoco>')
        data = mujoco.MjData(model)
        data.qpos[0] = float("nan")
        mujoco.mj_checkPos(model, data)  # another MuJoCo warning: shown
        warnings.warn("a warning of ours")  # shown
        alarm = ("E1219 21:00:00.000000 1 slow_operation_alarm.cc:73] \n********************************\n"
                 "[Compiling module jit_step] Very slow compile?  If you want to file a bug, run with envvar "
                 "XLA_FLAGS=--xla_dump_to=/tmp/foo and attach the results.\n********************************\n")
        os.write(2, alarm.encode())
        os.write(2, b"E1219 21:00:01.000000 1 other.cc:9] an XLA line of its own\n")
        os.write(2, ("E1219 21:02:00.000000 1 slow_operation_alarm.cc:140] The operation took 2m1s\n" +
                     alarm.split("] ", 1)[1]).encode())  # when the compile ends: the same block again
        print("our own message", file=sys.stderr)
        return 0

    cli.COMMANDS["plot"] = (cli.COMMANDS["plot"][0], noisy)
    sys.exit(cli.main(["plot", "anywhere"]))
    '''
)


def test_the_command_keeps_exactly_the_known_third_party_notices_off_the_terminal(tmp_path):
    done = subprocess.run([sys.executable, "-c", NOISY], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, JAX_PLATFORMS="cpu"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    err = done.stderr
    assert "settotalmass" not in err and quiet.BRAX_UNMAINTAINED not in err
    assert "slow compile" not in err.lower() and "The operation took" not in err and "*****" not in err
    assert "WARNING: Nan, Inf or huge value in QPOS at DOF 0" in err and "UserWarning: a warning of ours" in err
    assert "an XLA line of its own" in err and "our own message" in err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_the_notices_the_command_keeps_off_are_what_mujoco_and_brax_say():
    # Without the command's filters the libraries say them (so the test above is not vacuous), in these words.
    import mujoco
    import warnings
    from brax.io import mjcf

    said, before = [], mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(said.append)
    try:
        with warnings.catch_warnings(record=True) as shown:
            warnings.simplefilter("always")
            mjcf.loads('<mujoco><compiler settotalmass="2"/><worldbody><body><joint type="hinge"/>'
                       '<geom size="0.1" mass="1"/></body></worldbody></mujoco>')  # fmt: skip
    finally:
        mujoco.set_mju_user_warning(before)
    assert any(quiet.MUJOCO_DEPRECATIONS[0] in message for message in said), said
    brax = [w for w in shown if quiet.BRAX_UNMAINTAINED in str(w.message)]
    assert len(brax) == 1 and brax[0].category is UserWarning and "brax" in brax[0].filename


def test_the_alarm_filter_forwards_everything_else_byte_for_byte():
    lines = [b"plain\n", b"E1 slow_operation_alarm.cc:1] \n", b"*" * 32 + b"\n",
             b"Constant folding an instruction is taking > 1s:\n", b"*" * 32 + b"\n", b"tail without newline"]
    done = subprocess.run([sys.executable, "-I", "-S", "-c", quiet._FILTER], input=b"".join(lines),
                          capture_output=True, timeout=60)  # fmt: skip
    assert done.returncode == 0 and done.stdout == b"".join(lines)  # another alarm of XLA's is forwarded whole
