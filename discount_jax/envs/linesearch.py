"""MJX's line search without its idle iterations under `vmap` (same values; on by default, see BENCHMARKS.md).

mujoco-mjx runs its line search as `_while_loop_scan(cond, body, init, max_iter)`: a `scan` of
`max_iter` steps, each `cond(c, body, no-op)` with `c = cond(val)`.  Under `vmap` the `cond`
becomes a `select`, so a batched step pays for all `max_iter` iterations (50 for halfcheetah,
hopper, walker2d) although most line searches end after a few.  `chunked_while_loop_scan`
runs the same steps in chunks of `chunk` inside a `while_loop` that stops once every env's
`c` is false: an env's value sees exactly the same sequence of `body` calls (tested exactly on a
toy search), so the results are the same up to how XLA rounds the code around either loop (a
MuJoCo trajectory: to float rounding); the batch pays for the slowest env's count rounded up to
a chunk, plus one host read-back of the loop condition per chunk.  Each chunk's `scan` is unrolled:
a rolled chunk's carry copies were most of its cost.  Where the cap fits in one chunk (ant and
humanoid: 4) a large batch has nothing to skip and the `while`'s read-back only adds time, so such a
cap keeps MJX's own loop (no `while`; `chunked_linesearch`).  Timings: BENCHMARKS.md, "MJX's line
search in chunks".
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, Iterator

import jax.numpy as jnp
from jax import lax

from discount_jax.checks import check_int

DEFAULT_CHUNK = 8  # make_env's default on the MJX tasks; 0: MJX's own loop


def chunked_while_loop_scan(cond_fun: Callable, body_fun: Callable, init_val: Any, max_iter: int, chunk: int) -> Any:
    """`body` while `cond`, at most `max_iter` times, checked for the whole batch every `chunk` steps.

    The chunks tile `max_iter` exactly (`max_iter // chunk` chunks of `chunk`, then one of the rest),
    because under `vmap` a step past the cap would still compute `body` (its `cond` is a `select`).
    Each chunk's `scan` is unrolled.
    """

    def step(carry, _):
        val, go, i = carry
        val = lax.cond(go, body_fun, lambda v: v, val)
        go = go & cond_fun(val)
        return (val, go, i + 1), None

    def chunks(carry, length: int, end: int):
        """While some env goes on and fewer than `end` steps ran: `length` more steps."""
        run = lambda c: lax.scan(step, c, None, length=length, unroll=length)[0]  # noqa: E731
        return lax.while_loop(lambda c: c[1] & (c[2] < end), run, carry)

    carry = (init_val, cond_fun(init_val), jnp.zeros((), jnp.int32))
    full, rest = divmod(max_iter, chunk)
    if full:
        carry = chunks(carry, chunk, full * chunk)
    if rest:
        carry = chunks(carry, rest, max_iter)
    return carry[0]


def check_chunk(chunk: Any) -> None:
    """A chunk length K >= 1, or 0 for MJX's own loop; `ValueError` naming the value otherwise."""
    check_int("mjx_linesearch_chunk", chunk, minimum=0, allowed=f"0: MJX's own loop; None: the default, {DEFAULT_CHUNK}")


def available() -> bool:
    """Whether this mujoco-mjx runs its line search as the `_while_loop_scan` this module replaces."""
    from mujoco.mjx._src import solver

    return hasattr(solver, "_while_loop_scan")


def resolve_chunk(chunk: int | None) -> int:
    """The chunk to use: `chunk` as asked, or for None the default where this MJX allows it (else 0)."""
    if chunk is None:
        return DEFAULT_CHUNK if available() else 0
    check_chunk(chunk)
    return chunk


@contextlib.contextmanager
def chunked_linesearch(chunk: int | None) -> Iterator[None]:
    """While tracing inside it, MJX's line search runs in chunks of `chunk` (None or 0: unchanged).

    A cap of at most `chunk` (ant, humanoid: 4) keeps MJX's own loop: one chunk has nothing to skip at a
    large batch but would add the `while`'s read-back (module doc).  An unrolled chunk without the
    `while` is not offered: XLA fused it with the code around it and ant's q moved by float rounding
    (8e-8 after 12 steps, 2 envs, CPU), where a `while` or a rolled `scan` keeps the values bit for bit.
    """
    if not chunk:
        yield
        return
    from mujoco.mjx._src import solver

    if not available():  # another MJX: its line search is not this loop
        raise RuntimeError("this mujoco-mjx has no solver._while_loop_scan; mjx_linesearch_chunk needs 3.17's")
    original = solver._while_loop_scan

    def loop(cond_fun: Callable, body_fun: Callable, init_val: Any, max_iter: int) -> Any:
        if max_iter <= chunk:  # one chunk: nothing to skip, MJX's own loop
            return original(cond_fun, body_fun, init_val, max_iter)
        return chunked_while_loop_scan(cond_fun, body_fun, init_val, max_iter, chunk)

    solver._while_loop_scan = loop
    try:
        yield
    finally:
        solver._while_loop_scan = original
