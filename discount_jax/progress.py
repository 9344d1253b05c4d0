"""What a running sweep tells its user: one flushed line per event, and a progress bar per stage.

The lines say what compiles (with its size, then its time), what a resume reuses and where it continues,
and which unfinalised checkpoint it discards; they are flushed at once so that a log read during a long
compile is up to date.  The bar counts a stage's iterations and shows its runs' mean episode return.
"""

from __future__ import annotations

import numpy as np


def say(message: str) -> None:
    """One status line of a sweep, flushed at once."""
    print(message, flush=True)


def progress_bar(total: int, desc: str, enabled: bool, initial: int):
    """A tqdm bar of `total` iterations starting at `initial` (a resumed stage); disabled: draws nothing."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="it", initial=initial, disable=not enabled, dynamic_ncols=True)


def update_bar(bar, n: int, returns: np.ndarray) -> None:
    """Advances `bar` by `n` iterations, showing the mean of the finite `returns` (one per run)."""
    finite = returns[np.isfinite(returns)]
    if finite.size:
        bar.set_postfix(mean_return=f"{finite.mean():.1f}", refresh=False)
    bar.update(n)
