"""Critic targets, advantages and actor weights (SPEC §4), as small functions over one stream.

Time is the leading axis; `_t` is the value at `t`, `_tp1` at `t + 1`.  Masks
`m_t = 1 - terminal_t` cut bootstrapping at terminals (including the time limit).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def mc_returns(reward_tp1: jax.Array, mask_t: jax.Array, bootstrap: jax.Array, gamma: jax.Array) -> jax.Array:
    """`G_t = R_{t+1} + gamma m_t G_{t+1}`, `G_K = bootstrap = v(S_K)`; arrays `[K, ...]`."""

    def back(g_tp1, x):
        r, m = x
        g = r + gamma * m * g_tp1
        return g, g

    _, g = lax.scan(back, bootstrap, (reward_tp1, mask_t), reverse=True)
    return g


def td_errors(reward_tp1, mask_t, v_t, v_tp1, gamma) -> jax.Array:
    """`delta_t(gamma) = R_{t+1} + gamma m_t v(S_{t+1}) - v(S_t)`."""
    return reward_tp1 + gamma * mask_t * v_tp1 - v_t


def gae(delta_t: jax.Array, mask_t: jax.Array, gamma: jax.Array, lam: jax.Array) -> jax.Array:
    """`A_t = delta_t + gamma lam m_t A_{t+1}`, `A_K = 0`; with `lam = 0` this is `delta_t` (the paper)."""

    def back(a_tp1, x):
        d, m = x
        a = d + gamma * lam * m * a_tp1
        return a, a

    _, adv = lax.scan(back, jnp.zeros_like(delta_t[0]), (delta_t, mask_t), reverse=True)
    return adv


def normalize_advantages(adv: jax.Array) -> jax.Array:
    """`(A - mean) / std` over the whole batch (std with ddof = 1, as torch's `.std()`)."""
    return (adv - jnp.mean(adv)) / (jnp.std(adv, ddof=1) + 1e-8)


def td_ex_target(reward_j: jax.Array, mask_j: jax.Array, v_next_j: jax.Array, weight_j: jax.Array, gamma) -> jax.Array:
    """`y = 1/(N+1) sum_{j=0..N} [R^j + gamma m^j v(S^j_{t+1})]` over the last axis.

    Column 0 is the real transition; `weight_j` (0 or 1) masks the padded
    successors `j > N`, so `N = 0` is plain TD(0): `R + gamma m v(S_{t+1})`.
    """
    one_step = reward_j + gamma * mask_j * v_next_j
    return jnp.sum(weight_j * one_step, axis=-1) / jnp.sum(weight_j, axis=-1)


def fhtd_targets(reward: jax.Array, mask: jax.Array, heads_next: jax.Array) -> jax.Array:
    """`y^i = R + m v^{i-1}(S')` for `i = 1..h_max`, with `v^0 = 0`; `heads_next [..., h_max]`."""
    shifted = jnp.concatenate([jnp.zeros_like(heads_next[..., :1]), heads_next[..., :-1]], axis=-1)
    return reward[..., None] + mask[..., None] * shifted


def fhtd_head_weights(h_max: int, horizon: jax.Array, fhtd_param: jax.Array) -> jax.Array:
    """Loss weight per head: param 1 trains heads `1..H`, param 2 trains all `h_max`."""
    index = jnp.arange(1, h_max + 1)
    trained = jnp.where(fhtd_param == 2, True, index <= horizon)
    return trained.astype(jnp.float32)


def select_head(heads: jax.Array, horizon: jax.Array) -> jax.Array:
    """`v^H` from heads `[..., h_max]` (column `H - 1`) with a traced `H`."""
    index = jnp.clip(horizon - 1, 0, heads.shape[-1] - 1)
    return jnp.take(heads, index, axis=-1)


def discount_weights(t: jax.Array, gamma: jax.Array) -> jax.Array:
    """`gamma^t` with `t` the episode step of each sample (`0^0 = 1`)."""
    return jnp.where(t == 0, 1.0, jnp.power(gamma, t.astype(jnp.float32)))


def actor_weightings(t: jax.Array, gamma: jax.Array) -> jax.Array:
    """Every actor weighting of `config.ACTOR_WEIGHTINGS` at steps `t`, stacked on a leading axis of 5:

    `1`, `gamma^t`, `1 - gamma^(t+1)`, `1 / (t+1)`, `log(t+1)`.
    """
    discount = discount_weights(t, gamma)
    t_plus_1 = t.astype(jnp.float32) + 1.0
    return jnp.stack([jnp.ones_like(discount), discount, 1.0 - discount * gamma, 1.0 / t_plus_1, jnp.log(t_plus_1)])
