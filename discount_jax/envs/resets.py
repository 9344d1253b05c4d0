"""Fresh auto-resets computed only where an episode ended, also under (nested) `vmap`.

`Env.step` needs, for every env whose episode just ended, a fresh random start
state.  Written plainly — `where(done, reset(key), next)` — a batch computes a
reset for every env at every step, because under `vmap` a `cond` on a batched
predicate becomes a `select` that evaluates both sides.  A Brax MJX reset runs
`mjx.forward` (solver included), which made our halfcheetah step much slower
than the raw one (BENCHMARKS.md).

`masked_reset(reset)` returns `fresh(done, key, t0, current)`: `reset(key, t0)`
where `done > 0.5`, `current` elsewhere.  Its batching rule
(`jax.custom_batching.custom_vmap`) merges every batch axis (envs within runs
within a grid) into one, so the predicates below are about the whole batch and
stay real branches:

- the batch is cut into one block per device (`blocks`), and in each block
  the indices of the ended entries are packed into `K = ceil(size / 8)`
  slots (`nonzero(size=K)`), reset there and scattered back, K at a time,
  in a `while` loop of `ceil(max ended per block / K)` rounds: none when no
  episode ended, one when few did.  One copy of the reset's code is compiled.
  When every env ends at once (a time limit reached in step) that is 8
  rounds of `n / 8` resets, once per episode.
- the fresh states are scattered straight into `current` (the loop's carry),
  so nothing is built for the entries that did not end: no zero-filled batch
  of states and no select of it afterwards (a profile found the scatter-back,
  copies and a select about half of the reset's device time; BENCHMARKS.md).

A start pool (`refill_pools`; `EnvConfig(start_pool=P)`, 8 by default on the
MuJoCo tasks) goes the other way: each env holds the starts of its next P
episodes, takes one with a plain select when its episode ends, and when any
env of the batch has used its last, every env's pool is drawn again at once,
P draws as wide as the whole batch.  A round then comes once per P episodes
of the batch's fastest env rather than on nearly every step, at the price of
P start states held per env (ant: 12 KB each, humanoid 20 KB); BENCHMARKS.md,
"A start pool", gives its effect.

The values are the same reset of the same key as the plain version, up to
floating-point reassociation (XLA compiles a batch of K resets differently
from one of n; with MJX they differ by ~1e-6): only the amount of work changes.

`Env` holds one of the two schemes, `MaskedReset` or `StartPool`, chosen once when it is built
(`scheme(start_pool)`); both answer the same two calls, so its `step` does not branch on which.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct
from jax import lax
from jax.custom_batching import custom_vmap

SLOT_FRACTION = 8  # K = ceil(n / SLOT_FRACTION) packed reset slots for a batch of n


def blocks(n: int) -> int:
    """Blocks the merged batch is packed in: one per device when they divide it.

    The sweep shards the run axis (the outermost, so the merged axis is run-major)
    over all devices; packing per block keeps each device's resets on that device
    instead of gathering every ended env of the whole batch onto every device.
    """
    devices = jax.device_count()
    return devices if n % devices == 0 else 1


def masked_reset(reset: Callable[[jax.Array, jax.Array], Any]) -> Callable[[jax.Array, jax.Array, jax.Array, Any], Any]:
    """`fresh(done, key, t0, current)`: `reset(key, t0)` where `done`, `current` where not; see the module docstring.

    `current` has the structure, shapes and dtypes of `reset`'s result (checked).
    """

    def check(current: Any, key: jax.Array, t0: jax.Array, lead: tuple[int, ...] = ()) -> None:
        spec = lambda x: jax.ShapeDtypeStruct(x.shape[len(lead):], x.dtype)  # noqa: E731
        want = jax.eval_shape(reset, spec(key), spec(t0))
        got = jax.tree.map(spec, current)
        if jax.tree.structure(want) != jax.tree.structure(got) or jax.tree.leaves(want) != jax.tree.leaves(got):
            raise ValueError(f"masked_reset: `current` must look like reset's result {want}, got {got}")

    @custom_vmap
    def flat(done: jax.Array, keys: jax.Array, t0: jax.Array, current: Any) -> Any:
        """The batched case on one merged axis of length n, packed per block of n / B entries."""
        n = done.shape[0]
        check(current, keys, t0, (n,))
        if n == 0:
            return current
        b = blocks(n)
        size = n // b
        slots = max(1, math.ceil(size / SLOT_FRACTION))
        block = lambda x: x.reshape((b, size) + x.shape[1:])  # noqa: E731
        ended = block(done > 0.5)  # [B, size]
        keys, t0 = block(keys), block(t0)
        count = jnp.sum(ended.astype(jnp.int32), axis=1)  # per block
        rank = jnp.cumsum(ended.astype(jnp.int32), axis=1) - 1  # the order of each ended entry in its block

        def reset_next(carry):
            # Per block, the ended entries of ranks [first, first + slots), packed; unused slots point
            # past the block's end, and their (wasted) resets are dropped by the scatter.
            first, out = carry
            chosen = ended & (rank >= first) & (rank < first + slots)
            index = jax.vmap(lambda c: jnp.nonzero(c, size=slots, fill_value=size)[0])(chosen)  # [B, slots]
            source = jnp.minimum(index, size - 1)
            at = lambda x: source.reshape(source.shape + (1,) * (x.ndim - 2))  # noqa: E731
            take = lambda x: jnp.take_along_axis(x, at(x), axis=1)  # noqa: E731
            fresh = jax.vmap(jax.vmap(reset))(take(keys), take(t0))
            put = jax.vmap(lambda z, i, f: z.at[i].set(f, mode="drop"))
            return first + slots, jax.tree.map(lambda z, f: put(z, index, f), out, fresh)

        def rounds(current):  # ceil(max block count / slots) rounds; one copy of the reset's code
            start = (jnp.int32(0), jax.tree.map(block, current))
            out = lax.while_loop(lambda carry: carry[0] < jnp.max(count), reset_next, start)[1]
            return jax.tree.map(lambda y: y.reshape((n,) + y.shape[2:]), out)

        # The outer branch keeps the loop (and its carry) out of the common step where nothing ended.
        return lax.cond(jnp.max(count) > 0, rounds, lambda current: current, current)

    flat.def_vmap(_merging_rule(flat))

    @custom_vmap
    def fresh(done: jax.Array, key: jax.Array, t0: jax.Array, current: Any) -> Any:
        """The unbatched case: a real branch."""
        check(current, key, t0)
        return lax.cond(done > 0.5, lambda: reset(key, t0), lambda: current)

    fresh.def_vmap(_flat_rule(flat))
    return fresh


Draw = Callable[[jax.Array, jax.Array], Any]  # `draw(episode, key)`: one env's start of episode `episode`


@struct.dataclass
class Pool:
    """An env's pool: the starts of its episodes `first .. first + P - 1`, leading axis P (warp's shared
    fields left out)."""

    starts: Any
    first: jax.Array  # int32 episode index of `starts[0]`


@dataclasses.dataclass(frozen=True)
class MaskedReset:
    """Each start computed where an episode ended, in packed rounds (`masked_reset`); no pool is held."""

    size: int = 0  # starts held per env

    def initial(self, draw: Draw, key: jax.Array, episode: jax.Array) -> None:
        """The pool of a fresh env: none."""
        return None

    def next_start(self, draw: Draw, done: jax.Array, episode: jax.Array, key: jax.Array, pool: None,
                   current: Any) -> tuple[Any, None]:  # fmt: skip
        """`(start, pool)`: `draw(episode, key)` where `done`, `current` elsewhere; no pool."""
        return masked_reset(draw)(done, episode, key, current), pool


@dataclasses.dataclass(frozen=True)
class StartPool:
    """Each env holds the starts of its next `size` episodes, refilled all at once (`refill_pools`)."""

    size: int

    def initial(self, draw: Draw, key: jax.Array, episode: jax.Array) -> Pool:
        """The pool of an env in episode `episode`: the starts of the `size` episodes after it."""
        return Pool(next_starts(draw, self.size, key, episode), episode + 1)

    def next_start(self, draw: Draw, done: jax.Array, episode: jax.Array, key: jax.Array, pool: Pool,
                   current: Any) -> tuple[Any, Pool]:  # fmt: skip
        """`(start, pool)`: the pool's start of `episode` where `done` (a plain select: no branch, no
        read-back), `current` elsewhere; the pool refilled before it runs dry, since the next episode's start
        must be in it at every step."""
        index = jnp.clip(episode - pool.first, 0, self.size - 1)

        def take(pooled: jax.Array, now: Any) -> jax.Array:
            ended = jnp.broadcast_to(done > 0.5, jnp.shape(now))
            return lax.select(ended, pooled[index], jnp.asarray(now, pooled.dtype))

        start = jax.tree.map(take, pool.starts, current)
        need = (episode + 1 - pool.first >= self.size).astype(jnp.float32)
        return start, self.refill(draw, need, key, episode, pool)

    def refill(self, draw: Draw, need: jax.Array, key: jax.Array, episode: jax.Array, pool: Pool) -> Pool:
        """The pool refilled with its next `size` starts where any env of the batch `need`s it, unchanged
        otherwise (`refill_pools`)."""
        starts, first = refill_pools(draw, self.size)(need, key, episode, pool.starts, pool.first)
        return Pool(starts, first)


def scheme(start_pool: int) -> MaskedReset | StartPool:
    """The reset scheme of an env holding `start_pool` starts per env (0: none, masked resets)."""
    return StartPool(start_pool) if start_pool else MaskedReset()


def refill_pools(draw: Callable[[jax.Array, jax.Array], Any], size: int) -> Callable[..., tuple[Any, jax.Array]]:
    """`refill(need, key, episode, pool, first) -> (pool, first)` for pools of the next `size` episode starts.

    An env's pool holds `draw(first + j, key)` for `j < size`.  Where any entry of the whole
    batch needs it (`need > 0.5`), *every* entry's pool becomes its next `size` starts,
    `draw(episode + 1 + j, key)`, and `first = episode + 1`; otherwise all are unchanged.
    Refilling all at once is what makes a pool cheap: the refill is `size` draws at the whole
    batch's width (`lax.map` over `j`, so never more worlds at once than the batch), and it
    comes once per `size` episodes of the batch's fastest env instead of a packed round on
    every step where any episode ended.  Its batching rule merges every batch axis, as
    `masked_reset`'s does, so the predicate is about the whole batch and stays a real branch.
    """

    fill = lambda key, episode: next_starts(draw, size, key, episode)  # noqa: E731

    @custom_vmap
    def flat(need, keys, episodes, pool, first):  # a merged batch; the draws are [n, size, ...]
        refilled = lambda: (jax.vmap(fill)(keys, episodes), episodes + 1)  # noqa: E731
        return lax.cond(jnp.any(need > 0.5), refilled, lambda: (pool, first))

    flat.def_vmap(_merging_rule(flat))

    @custom_vmap
    def one(need, key, episode, pool, first):
        return lax.cond(need > 0.5, lambda: (fill(key, episode), episode + 1), lambda: (pool, first))

    one.def_vmap(_flat_rule(flat))
    return one


def next_starts(draw: Callable[[jax.Array, jax.Array], Any], size: int, key: jax.Array, episode: jax.Array) -> Any:
    """One env's pool after `episode`: `draw(episode + 1 + j, key)` stacked over `j < size` (a `lax.map`, so
    under `vmap` each draw is one batch as wide as the env batch)."""
    return lax.map(lambda j: draw(episode + 1 + j, key), jnp.arange(size, dtype=episode.dtype))


def batch_at_most(limit: int, message: str) -> Callable[[jax.Array], jax.Array]:
    """An identity on arrays that raises `ValueError(message.format(n=n))`, while tracing, if the array's
    batch axes (all of them, nested `vmap`s merged) hold `n > limit` entries.  Unbatched, `n` = 1.

    Only the axes the array is batched on are seen (JAX calls an unbatched function once), so pass a value
    that depends on every batched input, as `Env` passes `done`."""

    def refuse(n: int) -> None:
        if n > limit:
            raise ValueError(message.format(n=n))

    @custom_vmap
    def flat(x: jax.Array) -> jax.Array:
        refuse(x.shape[0])
        return x

    flat.def_vmap(_merging_rule(flat))

    @custom_vmap
    def one(x: jax.Array) -> jax.Array:
        refuse(1)
        return x

    one.def_vmap(_flat_rule(flat))
    return one


def _merging_rule(flat: Callable) -> Callable:
    """The `custom_vmap` rule of `flat`, a function of arguments batched on one leading axis: another batch
    axis outside is merged with that one (outer-major), `flat` runs on the merged batch, and the result is
    split again.  So nested `vmap`s all reach one `flat` that sees the whole batch."""

    def rule(axis_size: int, in_batched, *args):
        args = _broadcast_all(axis_size, in_batched, args)
        inner = args[0].shape[1]  # explicit sizes: MJX states hold zero-size leaves
        merge = lambda x: x.reshape((axis_size * inner,) + x.shape[2:])  # noqa: E731
        out = flat(*(jax.tree.map(merge, a) for a in args))
        out = jax.tree.map(lambda y: y.reshape((axis_size, inner) + y.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    return rule


def _flat_rule(flat: Callable) -> Callable:
    """The `custom_vmap` rule of an unbatched function: its first batch axis is `flat`'s merged one."""

    def rule(axis_size: int, in_batched, *args):
        out = flat(*_broadcast_all(axis_size, in_batched, args))
        return out, jax.tree.map(lambda _: True, out)

    return rule


def _broadcast(x: jax.Array, batched: bool, size: int) -> jax.Array:
    return x if batched else jnp.broadcast_to(x, (size,) + jnp.shape(x))


def _broadcast_all(size: int, in_batched: Any, args: tuple) -> tuple:
    """Every argument (pytrees too) with the batch axis of length `size` in front."""
    return tuple(jax.tree.map(lambda x, b: _broadcast(x, b, size), arg, batched) for arg, batched in zip(args, in_batched))
