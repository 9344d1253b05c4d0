"""MJX's line search without its idle iterations under `vmap` (same values; opt-in, see BENCHMARKS.md).

mujoco-mjx runs its line search as `_while_loop_scan(cond, body, init, max_iter)`: a `scan` of
`max_iter` steps, each `cond(c, body, no-op)` with `c = cond(val)`.  Under `vmap` the `cond`
becomes a `select`, so a batched step pays for all `max_iter` iterations (50 for halfcheetah,
hopper, walker2d) although most line searches end after a few.  `chunked_while_loop_scan`
runs the same steps in chunks of `chunk` inside a `while_loop` that stops once every env's
`c` is false: an env's value sees exactly the same sequence of `body` calls, so the results
are identical (tested bit for bit); the batch pays for the slowest env's count rounded up to
a chunk, plus one host read-back of the loop condition per chunk.
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, Iterator

import jax.numpy as jnp
from jax import lax


def chunked_while_loop_scan(cond_fun: Callable, body_fun: Callable, init_val: Any, max_iter: int, chunk: int,
                            unroll: bool = False) -> Any:  # fmt: skip
    """`body` while `cond`, at most `max_iter` times, checked for the whole batch every `chunk` steps.

    `unroll=True` unrolls each chunk's scan (same values; for timing whether the loop's own carry copies matter).
    """

    def step(carry, _):
        val, go, i = carry
        go = go & (i < max_iter)
        val = lax.cond(go, body_fun, lambda v: v, val)
        go = go & cond_fun(val)
        return (val, go, i + 1), None

    def chunk_of_steps(carry):
        return lax.scan(step, carry, None, length=chunk, unroll=chunk if unroll else 1)[0]

    def more(carry):
        _, go, i = carry
        return go & (i < max_iter)

    start = (init_val, cond_fun(init_val), jnp.zeros((), jnp.int32))
    return lax.while_loop(more, chunk_of_steps, start)[0]


def check_chunk(chunk: Any) -> None:
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"mjx_linesearch_chunk must be an integer >= 1 (or None: MJX's own loop), got {chunk!r}")


@contextlib.contextmanager
def chunked_linesearch(chunk: int | None, unroll: bool = False) -> Iterator[None]:
    """While tracing inside it, MJX's line search runs in chunks of `chunk` (None: unchanged)."""
    if chunk is None:
        yield
        return
    from mujoco.mjx._src import solver

    if not hasattr(solver, "_while_loop_scan"):  # another MJX: its line search is not this loop
        raise RuntimeError("this mujoco-mjx has no solver._while_loop_scan; mjx_linesearch_chunk needs 3.17's")
    original = solver._while_loop_scan
    solver._while_loop_scan = lambda c, b, v, n: chunked_while_loop_scan(c, b, v, n, chunk, unroll)
    try:
        yield
    finally:
        solver._while_loop_scan = original
