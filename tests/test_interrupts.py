"""Ctrl-C and SIGTERM stop a real sweep promptly with one line (what stopped, what is safe, how to go on), and
expected failures end in one line: `discount-jax CMD: error: ...`, exit 2, the traceback only with --debug."""

import errno
import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time

import pandas as pd
import pytest

from discount_jax import cli, interrupts, results

# The subprocesses are forked by Popen with a preexec_fn; JAX warns about forking a threaded process.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")

# A probe experiment with a scale of its own (an experiment file may add one): 8 chunks of 2 iterations and
# a checkpoint every 2 chunks, long enough on a CPU to be stopped in the middle of a stage.
EXPERIMENT = textwrap.dedent(
    """
    from discount_jax import experiment as E
    from discount_jax.experiment import Config, Experiment

    E.SCALES["probe-long"] = E.Scale(total_steps=2048 * 16, seeds=2, search_seeds=1,
                                     lr_grid=((3e-4, 3.0), (1e-3, 1.0)), rollout_length=2048, num_minibatches=8,
                                     epochs=4, chunk_iterations=2, checkpoint_every=2)
    EXPERIMENT = Experiment(name="probe-long", title="Probe", tasks=("probe",), tiny_tasks=("probe",),
                            configs=(Config.of("PPO", "ppo", gamma_critic=0.9),))
    """
)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("interrupts")
    (root / "probe_long.py").write_text(EXPERIMENT)
    # Each subprocess compiles the same programs: JAX's persistent cache lets the later ones load them.
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(root / "jax-cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")  # fmt: skip
    return root, env


def sweep_args(root, out):
    return ["sweep", str(root / "probe_long.py"), "--scale", "probe-long", "--out", str(out), "--no-progress",
            "--no-plot"]  # fmt: skip


def start(args, env):
    """The command as a user's shell starts it: SIGINT at its default (a background job of a
    non-interactive shell would start with it ignored, and the command then leaves it so)."""
    return subprocess.Popen([sys.executable, "-m", "discount_jax", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip


@pytest.fixture(scope="module")
def uninterrupted(setup):
    root, env = setup
    out = root / "whole"
    done = subprocess.run([sys.executable, "-m", "discount_jax", *sweep_args(root, out)], env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "compiling probe-search: 2 runs x 16 iterations (chunks of 2)" in done.stdout
    return out


def wait_for(predicate, process, timeout=300.0):
    end = time.monotonic() + timeout
    while not predicate():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)


def test_sigterm_mid_stage_says_what_is_safe_and_its_command_resumes_to_the_uninterrupted_result(
    setup, uninterrupted
):
    root, env = setup
    out = root / "terminated"
    process = start(sweep_args(root, out), env)
    checkpoint = out / "checkpoints" / "probe-search" / "4"
    wait_for(checkpoint.is_dir, process)  # the second checkpoint is finalised: the stage is half-way
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr
    line = stderr.strip().splitlines()[-1]
    assert line.startswith("discount-jax sweep: interrupted by SIGTERM during probe-search, chunk ")
    assert f"safe in {out}: checkpoints: probe-search up to chunk " in line
    command = shlex.split(line.split("continue with: ", 1)[1])
    assert command[0] == "discount-jax" and command[-1] == "--resume"
    assert not list(out.rglob("*.tmp"))  # no half-written file

    again = subprocess.run([sys.executable, "-m", "discount_jax", *command[1:]], env=env, capture_output=True,
                           text=True, timeout=600)  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "probe-search: resuming at chunk " in again.stdout
    resumed = pd.read_csv(out / "results.csv")
    pd.testing.assert_frame_equal(resumed, pd.read_csv(uninterrupted / "results.csv"), check_exact=True)
    pd.testing.assert_frame_equal(pd.read_csv(out / "chosen_lr.csv"), pd.read_csv(uninterrupted / "chosen_lr.csv"))


def test_ctrl_c_during_the_compile_stops_promptly_without_a_crash(setup):
    root, env = setup
    env = dict(env, JAX_COMPILATION_CACHE_DIR=str(root / "cold-cache"))  # a real compile, not a cache hit
    out = root / "interrupted"
    process = start(sweep_args(root, out), env)
    lines = []

    def compiling():
        lines.append(process.stdout.readline())
        return lines[-1].startswith("compiling probe-search")

    wait_for(compiling, process)
    time.sleep(0.5)  # inside XLA's compile now
    sent = time.monotonic()
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert time.monotonic() - sent < 10  # not at the end of the compile
    assert process.returncode == 130, stderr  # not -11: no crash on the way out
    assert "Traceback" not in stderr
    line = stderr.strip().splitlines()[-1]
    assert line.startswith("discount-jax sweep: interrupted by SIGINT during compiling probe-search; ")
    assert f"nothing finished or checkpointed yet in {out}" in line and line.endswith("--resume")


def test_a_signal_during_a_checkpoint_write_waits_for_it():
    with interrupts.handling():
        with pytest.raises(interrupts.Interrupted) as stop:
            with interrupts.deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.1)
                written = True  # the block finishes its work first
        assert written and stop.value.exit_code == 143 and stop.value.signal_name == "SIGTERM"
        assert stop.value.at("outer").at("inner").where == "outer"


def test_an_ignored_sigint_stays_ignored():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupts.handling():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, previous)


# ---------------------------------------------------------------- one-line errors


def run_cli(argv, capsys):
    code = cli.main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "fault, message",
    [
        (OSError(errno.EROFS, "Read-only file system"), "Read-only file system"),
        (OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
        (PermissionError(errno.EACCES, "Permission denied"), "Permission denied"),
    ],
)
def test_file_system_errors_end_in_one_line_naming_the_path(fault, message, tmp_path, monkeypatch, capsys):
    source = tmp_path / "source" / "ppo-gamma"
    source.mkdir(parents=True)
    (source / "config.json").write_text("{}")
    pd.DataFrame({"task": ["probe"], "iteration": [1], "episode_return": [1.0]}).to_csv(source / "results.csv")

    def fail(path, data):
        fault.filename = str(path)
        raise fault

    monkeypatch.setattr(results, "atomic_write_bytes", fail)
    argv = ["compact", str(tmp_path / "source"), str(tmp_path / "dest"), "--force"]
    code, err = run_cli(argv, capsys)
    assert code == 2
    assert err.strip() == f"discount-jax compact: error: {tmp_path / 'dest' / 'ppo-gamma' / 'config.json'}: {message}"
    with pytest.raises(OSError):  # --debug shows the traceback instead
        cli.main(["--debug", *argv])
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    with pytest.raises(OSError):
        cli.main(argv)


def test_an_out_directory_that_cannot_be_made_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, err = run_cli(["train", "--task", "probe", "--out", str(blocker / "out"), "--total-steps", "256",
                         "--rollout-length", "256"], capsys)  # fmt: skip
    assert code == 2 and err.strip() == f"discount-jax train: error: {blocker / 'out'}: Not a directory"


def test_plot_of_a_directory_without_results_says_so(tmp_path, capsys):
    code, err = run_cli(["plot", str(tmp_path / "missing")], capsys)
    assert code == 2 and err.strip() == (f"discount-jax plot: error: {tmp_path / 'missing'} is not a directory "
                                         "(give a sweep's or train's output directory)")  # fmt: skip
    (tmp_path / "sweep" / "ppo-gamma").mkdir(parents=True)
    (tmp_path / "sweep" / "ppo-gamma" / "config.json").write_text("{}")
    (tmp_path / "sweep" / "ppo-gamma" / "results.csv").write_text("task\n")
    code, err = run_cli(["plot", str(tmp_path / "sweep")], capsys)
    assert code == 2 and "holds no results" in err and f"it holds results in: {tmp_path / 'sweep' / 'ppo-gamma'}" in err
    assert len(err.strip().splitlines()) == 1
