"""Masked auto-resets: the same values as resetting everywhere, with real branches under nested vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from discount_jax import envs
from discount_jax.envs import resets


def toy_reset(key, t0):
    return {"x": jax.random.normal(key, (3,)), "t0": 2 * t0}


def current_states(n):
    """The states the entries that did not end keep (distinct from any reset's values)."""
    return {"x": jnp.full((n, 3), 100.0) + jnp.arange(n, dtype=jnp.float32)[:, None], "t0": -jnp.arange(n, dtype=jnp.int32)}


def reference(done, keys, t0, current):
    """What a reset everywhere, selected where done, gives (`current` elsewhere)."""
    full = jax.vmap(toy_reset)(keys, t0)
    pick = lambda f, c: jnp.where((done > 0.5).reshape((-1,) + (1,) * (f.ndim - 1)), f, c)  # noqa: E731
    return jax.tree.map(pick, full, current)


@pytest.mark.parametrize("ended", [[], [5], [0, 9], [1, 2, 3, 4, 5, 6, 7], list(range(12))])  # 0 to 6 rounds
def test_masked_reset_equals_resetting_everywhere(ended):
    n = 12
    done = jnp.zeros(n).at[jnp.asarray(ended, jnp.int32)].set(1.0)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    t0 = jnp.arange(n, dtype=jnp.int32)
    current = current_states(n)
    fresh = jax.jit(jax.vmap(resets.masked_reset(toy_reset)))(done, keys, t0, current)
    want = reference(done, keys, t0, current)
    for k in want:
        np.testing.assert_array_equal(fresh[k], want[k])
    # Nested (runs x envs), with an unbatched t0 and a `current` batched on the inner axis only.
    inner = jax.tree.map(lambda c: c[:4], current)
    nested = jax.vmap(jax.vmap(resets.masked_reset(toy_reset), (0, 0, None, 0)), (0, 0, None, None))
    got = jax.jit(nested)(done.reshape(3, 4), keys.reshape(3, 4, 2), jnp.int32(7), inner)
    want = reference(done, keys, jnp.full(n, 7, jnp.int32), jax.tree.map(lambda c: jnp.concatenate([c] * 3), inner))
    for k in want:
        np.testing.assert_array_equal(got[k].reshape(want[k].shape), want[k])


@pytest.mark.parametrize("ended", [[], [4], [0, 1, 2, 3, 11], list(range(12))])
def test_packing_per_device_block_gives_the_same_values(monkeypatch, ended):
    monkeypatch.setattr(resets, "blocks", lambda n: 3)  # as on 3 devices: blocks of 4 entries, 1 slot each
    n = 12
    done = jnp.zeros(n).at[jnp.asarray(ended, jnp.int32)].set(1.0)
    keys, t0, current = jax.random.split(jax.random.PRNGKey(2), n), jnp.arange(n, dtype=jnp.int32), current_states(n)
    fresh = jax.jit(jax.vmap(resets.masked_reset(toy_reset)))(done, keys, t0, current)
    want = reference(done, keys, t0, current)
    for k in want:
        np.testing.assert_array_equal(fresh[k], want[k])


def test_an_empty_batch_resets_nothing():
    fresh = jax.vmap(resets.masked_reset(toy_reset))(
        jnp.zeros(0), jnp.zeros((0, 2), jnp.uint32), jnp.zeros(0, jnp.int32), current_states(0)
    )
    assert fresh["x"].shape == (0, 3) and fresh["t0"].shape == (0,)


def test_unbatched_masked_reset_branches():
    key = jax.random.PRNGKey(1)
    fresh, current = resets.masked_reset(toy_reset), jax.tree.map(lambda c: c[2], current_states(3))
    out = fresh(jnp.float32(1.0), key, jnp.int32(3), current)
    np.testing.assert_array_equal(out["x"], toy_reset(key, 3)["x"])
    out = fresh(jnp.float32(0.0), key, jnp.int32(3), current)
    np.testing.assert_array_equal(out["x"], current["x"])
    assert "cond" in str(jax.make_jaxpr(fresh)(jnp.float32(1.0), key, jnp.int32(3), current))  # a real branch


def test_a_current_state_unlike_the_reset_is_refused_before_compiling():
    key, wrong = jax.random.PRNGKey(1), {"x": jnp.zeros(3), "t0": jnp.zeros((), jnp.float32)}  # t0 must be int32
    with pytest.raises(ValueError, match="`current` must look like reset's result"):
        resets.masked_reset(toy_reset)(jnp.float32(1.0), key, jnp.int32(3), wrong)
    with pytest.raises(ValueError, match="`current` must look like reset's result"):
        jax.vmap(resets.masked_reset(toy_reset))(jnp.ones(2), jax.random.split(key, 2), jnp.zeros(2, jnp.int32),
                                                  {"x": jnp.zeros((2, 4)), "t0": jnp.zeros(2, jnp.int32)})  # fmt: skip


def test_nested_vmap_resets_in_packed_rounds_over_the_merged_batch():
    nested = jax.vmap(jax.vmap(resets.masked_reset(toy_reset)))
    current = jax.tree.map(lambda c: c.reshape((3, 4) + c.shape[1:]), current_states(12))
    args = (jnp.zeros((3, 4)), jax.random.split(jax.random.PRNGKey(0), 12).reshape(3, 4, 2), jnp.zeros((3, 4), jnp.int32),
            current)  # fmt: skip
    jaxpr = jax.make_jaxpr(nested)(*args).jaxpr
    (loop,) = _equations(jaxpr, "while")  # rounds of packed resets, at the top
    # The toy reset draws normals (erf_inv): only for the K = 2 packed slots, never for all 12 entries.
    draws = [e.outvars[0].aval.shape for e in _equations(jaxpr, "erf_inv")]
    assert draws and all(shape == (1, 2, 3) for shape in draws)  # one block (one device), 2 slots
    assert loop.params["cond_jaxpr"].jaxpr.outvars[0].aval.shape == ()  # an unbatched predicate


def _equations(jaxpr, name):
    """Every equation called `name` in `jaxpr` and the jaxprs inside it (calls, branches)."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == name:
            yield eqn
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _equations(inner, name)


@pytest.mark.parametrize("start_pool", [0, 1, 2])
def test_env_step_under_nested_vmap_equals_the_plain_reset_everywhere(start_pool):
    # 2 x 12 envs (one block of 3 slots), episodes of 10 steps started at staggered positions: 7 envs end on
    # step 1 (3 rounds), 2 on step 3 (1 round), 15 on step 5 (5 rounds), none on most steps (no round); every
    # episode e starts from start(key, e).  With a pool of 1 every step where an episode ends refills all
    # pools; with 2, the first second ends (step 11) refill every env's pool, which then lasts to the end.
    env = envs.make_env("probe", length=10, start_pool=start_pool)
    runs, per_run = 2, 12
    keys = jax.random.split(jax.random.PRNGKey(0), runs * per_run).reshape(runs, per_run, 2)
    state = jax.vmap(jax.vmap(env.reset))(keys)
    index = jnp.arange(runs * per_run)
    position = jnp.where(index < 7, 9, jnp.where(index < 9, 7, 5)).astype(jnp.int32)
    state = state.replace(sim=state.sim.replace(position=position.reshape(runs, per_run)))
    step = jax.jit(jax.vmap(jax.vmap(env.step)))

    def plain(s, a):  # the definition: episode e of an env starts from start(key, e)
        nxt = env.transition(s, a)
        episode = s.episode + (nxt.done > 0.5).astype(jnp.int32)
        sim, obs, t = env.start(s.key, episode)
        pick = lambda f, x: jnp.where(nxt.done > 0.5, f, x)  # noqa: E731
        return nxt.replace(sim=jax.tree.map(pick, sim, nxt.sim), obs=pick(obs, nxt.obs), t=pick(t, nxt.t),
                           episode=episode)  # fmt: skip

    plain_step = jax.jit(jax.vmap(jax.vmap(plain)))
    ours = theirs = state
    ended, refills = [], 0
    for i in range(16):
        action = jax.random.uniform(jax.random.PRNGKey(i), (runs, per_run, env.action_size), minval=-1, maxval=1)
        before = ours
        ours, theirs = step(ours, action), plain_step(theirs, action)
        for name in ("sim", "obs", "t", "reward", "raw_reward", "done", "episode"):
            for a, b in zip(jax.tree.leaves(getattr(ours, name)), jax.tree.leaves(getattr(theirs, name))):
                np.testing.assert_array_equal(a, b)
        ended.append(int(np.sum(np.asarray(ours.done) > 0.5)))
        if start_pool:
            refills += int(np.any(np.asarray(ours.pool.first) != np.asarray(before.pool.first)))
            # Every env's pool holds the starts of its episodes pool.first .. pool.first + P - 1.
            for j in range(start_pool):
                sims = jax.vmap(jax.vmap(lambda k, e: env.start(k, e)[0]))(ours.key, ours.pool.first + j)
                pooled = jax.tree.map(lambda x: x[:, :, j], ours.pool.starts[0])  # noqa: B023
                for a, b in zip(jax.tree.leaves(sims), jax.tree.leaves(pooled)):
                    np.testing.assert_array_equal(a, b)
    assert ended[:5] == [7, 0, 2, 0, 15] and ended[10] == 7  # no round, one round and several
    assert int(ours.episode.min()) >= 1
    assert refills == {0: 0, 1: 6, 2: 1}[start_pool]  # the steps on which some env used its pool's last start


def test_an_unbatched_env_with_a_start_pool_starts_every_episode_as_without_one():
    # One env, no vmap: the pool's refill is a plain `cond`. Episodes of 3 steps, a pool of 2: refilled every
    # second episode; every episode e starts from start(key, e), as the packed reset gives it.
    pooled, plain = (envs.make_env("probe", length=3, start_pool=p) for p in (2, 0))
    step_pooled, step_plain = jax.jit(pooled.step), jax.jit(plain.step)
    a = b = None
    for i in range(13):
        a = pooled.reset(jax.random.PRNGKey(4)) if a is None else step_pooled(a, jnp.full((1,), 0.3 * i - 1))
        b = plain.reset(jax.random.PRNGKey(4)) if b is None else step_plain(b, jnp.full((1,), 0.3 * i - 1))
        for name in ("sim", "obs", "t", "reward", "done", "episode"):
            for x, y in zip(jax.tree.leaves(getattr(a, name)), jax.tree.leaves(getattr(b, name))):
                np.testing.assert_array_equal(x, y)
    assert int(a.episode) == 4 and int(a.pool.first) == 5  # refilled after episodes 2 and 4 began


def test_batch_at_most_counts_every_vmap_axis_while_tracing():
    check = resets.batch_at_most(12, "{n} worlds")
    x = jnp.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(jax.jit(jax.vmap(jax.vmap(check)))(x), x)  # 3 x 4 = 12: allowed, an identity
    assert float(check(jnp.float32(2.0))) == 2.0  # unbatched: one world
    with pytest.raises(ValueError, match="^13 worlds"):
        jax.jit(jax.vmap(check)).lower(jnp.zeros(13))
    with pytest.raises(ValueError, match="^24 worlds"):  # as in Env.branch: successors of each env
        jax.vmap(lambda y: jax.vmap(check)(y + jnp.zeros(2)))(jnp.zeros(12))
    # An axis the value is not batched on is not seen (JAX runs an unbatched call once): hence Env checks `done`.
    jax.vmap(lambda y: jax.vmap(check, in_axes=None, axis_size=2)(y))(jnp.zeros(12))
