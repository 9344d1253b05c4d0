"""The argument checks every module shares, written once: what counts as an integer, and how a refusal reads.

A leaf module (NumPy only), so that `envs`, which `config` imports, can use it too.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def is_int(value: Any, minimum: int) -> bool:
    """Whether `value` is an integer (Python's or NumPy's; not a bool) `>= minimum`."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= minimum


def check_int(name: str, value: Any, *, minimum: int, allowed: str = "") -> int:
    """`value` as an `int`, or `ValueError` naming `name`, what is allowed and `value` (as `repr`).

    `allowed` adds what else the message should say, in parentheses: `check_int("start_pool", -1,
    minimum=0, allowed="0: no pool")` reads "start_pool must be an integer >= 0 (0: no pool), got -1".
    """
    if not is_int(value, minimum):
        note = f" ({allowed})" if allowed else ""
        raise ValueError(f"{name} must be an integer >= {minimum}{note}, got {value!r}")
    return int(value)
