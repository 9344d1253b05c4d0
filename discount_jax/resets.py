"""Fresh auto-resets computed only where an episode ended, also under (nested) `vmap`.

`Env.step` needs, for every env whose episode just ended, a fresh random start
state.  Written plainly — `where(done, reset(key), next)` — a batch computes a
reset for every env at every step, because under `vmap` a `cond` on a batched
predicate becomes a `select` that evaluates both sides.  A Brax MJX reset runs
`mjx.forward` (solver included), which made our halfcheetah step 1.7x the raw
one at 1050 runs on an H100 (BENCHMARKS.md).

`masked_reset(reset)` returns `fresh(done, key, t0)`: `reset(key, t0)` where
`done > 0.5`, and zeros elsewhere (the caller selects).  Its batching rule
(`jax.custom_batching.custom_vmap`) merges every batch axis — envs within
runs within a grid — into one, so the predicates below are about the whole
batch and stay real branches:

- the indices of the ended entries are packed into `K = ceil(n / 8)` slots
  (`nonzero(size=K)`), reset there and scattered back, K at a time, in a
  `while` loop of `ceil(ended / K)` rounds: none when no episode ended, one
  when few did.  One copy of the reset's code is compiled.

The values are the same reset of the same key as the plain version: only the
amount of work changes.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

SLOT_FRACTION = 8  # K = ceil(n / SLOT_FRACTION) packed reset slots for a batch of n


def masked_reset(reset: Callable[[jax.Array, jax.Array], Any]) -> Callable[[jax.Array, jax.Array, jax.Array], Any]:
    """`fresh(done, key, t0)`: `reset(key, t0)` where `done`, zeros where not; see the module docstring."""

    def zeros(shape_of: Any, n: int | None = None) -> Any:
        lead = () if n is None else (n,)
        return jax.tree.map(lambda s: jnp.zeros(lead + s.shape, s.dtype), shape_of)

    @custom_vmap
    def flat(done: jax.Array, keys: jax.Array, t0: jax.Array) -> Any:
        """The batched case on one merged axis of length n."""
        n = done.shape[0]
        slots = max(1, math.ceil(n / SLOT_FRACTION))
        shape_of = jax.eval_shape(reset, keys[0], t0[0])
        ended = done > 0.5
        count = jnp.sum(ended.astype(jnp.int32))
        rank = jnp.cumsum(ended.astype(jnp.int32)) - 1  # the order of each ended entry among them

        def reset_next(carry):
            # The ended entries of ranks [first, first + slots), packed; unused slots point past
            # the end, and their (wasted) resets are dropped by the scatter.
            first, out = carry
            chosen = ended & (rank >= first) & (rank < first + slots)
            (index,) = jnp.nonzero(chosen, size=slots, fill_value=n)
            source = jnp.minimum(index, n - 1)
            fresh = jax.vmap(reset)(keys[source], t0[source])
            return first + slots, jax.tree.map(lambda z, f: z.at[index].set(f, mode="drop"), out, fresh)

        def rounds(_):  # ceil(count / slots) rounds; one copy of the reset's code
            return lax.while_loop(lambda carry: carry[0] < count, reset_next, (jnp.int32(0), zeros(shape_of, n)))[1]

        # The outer branch keeps the loop (and its carry) out of the common step where nothing ended.
        return lax.cond(count > 0, rounds, lambda _: zeros(shape_of, n), None)

    @flat.def_vmap
    def flat_rule(axis_size: int, in_batched, done, keys, t0):
        # Another batch axis outside: merge it with the one we have and recurse.
        done, keys, t0 = (_broadcast(x, b, axis_size) for x, b in zip((done, keys, t0), in_batched))
        inner = done.shape[1]  # explicit sizes: MJX states hold zero-size leaves
        merge = lambda x: x.reshape((axis_size * inner,) + x.shape[2:])  # noqa: E731
        out = flat(merge(done), merge(keys), merge(t0))
        out = jax.tree.map(lambda y: y.reshape((axis_size, inner) + y.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    @custom_vmap
    def fresh(done: jax.Array, key: jax.Array, t0: jax.Array) -> Any:
        """The unbatched case: a real branch."""
        shape_of = jax.eval_shape(reset, key, t0)
        return lax.cond(done > 0.5, lambda: reset(key, t0), lambda: zeros(shape_of))

    @fresh.def_vmap
    def fresh_rule(axis_size: int, in_batched, done, key, t0):
        done, key, t0 = (_broadcast(x, b, axis_size) for x, b in zip((done, key, t0), in_batched))
        out = flat(done, key, t0)
        return out, jax.tree.map(lambda _: True, out)

    return fresh


def _broadcast(x: jax.Array, batched: bool, size: int) -> jax.Array:
    return x if batched else jnp.broadcast_to(x, (size,) + jnp.shape(x))
