"""Signals become one `Interrupted`, raised where the disk is consistent; expected failures end in one line:
`discount-jax CMD: error: ...`, exit 2, the traceback only with --debug. (A real sweep stopped by SIGTERM and
Ctrl-C: tests/test_faults.py.)"""

import errno
import os
import signal
import time

import pandas as pd
import pytest

from discount_jax import cli, interrupts, results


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


def test_a_directory_holding_only_a_write_cut_short_counts_as_empty(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".sweep.json.abcd1234.tmp").write_text("{")  # a kill between mkstemp and os.replace
    assert results.prepare_out_dir(out) == out
    (out / "results.csv").write_text("task\n")
    with pytest.raises(FileExistsError, match="already holds results; pass --force"):
        results.prepare_out_dir(out)


def test_an_unreadable_checkpoint_is_one_line_and_a_bug_keeps_its_traceback(monkeypatch, capsys):
    from discount_jax.checkpoints import CheckpointError

    def refuse(args):
        raise CheckpointError("stage probe-search: its checkpoint after chunk 3 (DIR/3) cannot be read (truncated)")

    monkeypatch.setitem(cli.COMMANDS, "plot", (cli.COMMANDS["plot"][0], refuse))
    code, err = run_cli(["plot", "anywhere"], capsys)
    assert code == 2 and err.strip() == ("discount-jax plot: error: stage probe-search: its checkpoint after chunk 3 "
                                         "(DIR/3) cannot be read (truncated)")  # fmt: skip

    def bug(args):
        raise KeyError("a bug")

    monkeypatch.setitem(cli.COMMANDS, "plot", (cli.COMMANDS["plot"][0], bug))
    with pytest.raises(KeyError):
        cli.main(["plot", "anywhere"])
