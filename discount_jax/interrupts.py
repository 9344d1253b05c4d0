"""Ctrl-C and SIGTERM as one exception that stops a long command promptly, at a point where the disk is consistent.

`Interrupted` is raised in the main thread when SIGINT or SIGTERM arrives (while `handling()` is active). Python
runs signal handlers only between bytecodes of the main thread, so work that sits in C++ for minutes (an XLA
compile, waiting for a device computation) would delay the stop until it returns: `in_thread` runs such a call in
a worker thread and waits for it in short slices, and `wait_ready` polls arrays instead of blocking on them.
Inside a `polled()` block the handler only records the signal and those polls raise it (`check`): raised from
the handler itself, the exception could land in a callback where Python ignores it. A
worker still busy when the command stops is why the command ends with `os._exit` (`busy()`): letting the
interpreter tear down under a running XLA compile crashes it. `deferred()` holds a signal back while a checkpoint
is written, so a stop never leaves a half-written one.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from typing import Any, Callable, Iterator

import jax

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal's number, as shells report it
_POLL_S = 0.05


class Interrupted(BaseException):
    """A stop asked for by SIGINT or SIGTERM (a BaseException, so that `except Exception` does not swallow it).

    `where` names what was running when it arrived (set by the code it passes through, innermost first).
    """

    def __init__(self, signum: int):
        self.signum = signum
        self.where: str | None = None
        super().__init__(signal.Signals(signum).name)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 128 + self.signum)

    def at(self, where: str) -> "Interrupted":
        """Records `where`, unless an inner frame already has (the innermost description is the precise one)."""
        if self.where is None:
            self.where = where
        return self


class _State:
    """Signals seen and not yet raised, and how deep the current code is in polled and deferred blocks."""

    pending: list[int] = []
    polling = 0
    deferring = 0


_workers: list[threading.Thread] = []


def _on_signal(signum: int, frame: Any) -> None:
    """Outside a polled block, raise at once. Inside one, record it for the next `check` (an exception raised
    from a signal handler can land in a garbage-collector callback, where Python ignores it); a second signal
    outside a checkpoint's write raises at once all the same."""
    if _State.polling or _State.deferring:
        _State.pending.append(signum)
        if _State.deferring or len(_State.pending) < 2:
            return
    _State.pending.clear()
    raise Interrupted(signum)


def check() -> None:
    """Raises `Interrupted` for a signal recorded in a polled block (not inside a deferred one)."""
    if _State.pending and not _State.deferring:
        signum = _State.pending[0]
        _State.pending.clear()
        raise Interrupted(signum)


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """SIGTERM, and SIGINT unless it is ignored (as in a background job or under `nohup`), raise `Interrupted`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        current = signal.getsignal(signum)
        if current is signal.SIG_IGN:
            continue
        previous[signum] = current
        signal.signal(signum, _on_signal)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _State.pending.clear()


@contextlib.contextmanager
def polled() -> Iterator[None]:
    """A block whose long waits go through `in_thread` and `wait_ready`: a signal is raised at their next poll."""
    _State.polling += 1
    try:
        yield
    finally:
        _State.polling -= 1
    check()


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A signal arriving inside the block is raised when the block ends (after it has finished its writes)."""
    _State.deferring += 1
    try:
        yield
    finally:
        _State.deferring -= 1
    check()


def in_thread(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """`fn(*args, **kwargs)` in a daemon thread; the main thread waits in slices, so a signal stops it promptly."""
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as error:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = error

    worker = threading.Thread(target=work, daemon=True, name=f"discount-jax:{getattr(fn, '__name__', 'work')}")
    _workers.append(worker)
    worker.start()
    while worker.is_alive():
        worker.join(_POLL_S)
        check()
    _workers.remove(worker)
    if "error" in box:
        raise box["error"]
    return box["value"]


def wait_ready(tree: Any) -> Any:
    """Returns `tree` once every array in it is computed, polling so that a signal is seen within a slice."""
    arrays = [x for x in jax.tree.leaves(tree) if isinstance(x, jax.Array)]
    while not all(x.is_ready() for x in arrays):
        time.sleep(_POLL_S)
        check()
    check()
    return tree


def busy() -> bool:
    """Whether a worker of `in_thread` is still running (the process must then end with `os._exit`)."""
    return any(w.is_alive() for w in _workers)
