"""Actor (with the AuxPPO head), critic (with FHTD heads) and the observation normaliser (SPEC §2)."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

LOG_2PI = float(jnp.log(2.0 * jnp.pi))


def orthogonal(scale: float = 1.0):
    """`nn.initializers.orthogonal(scale)` for 2-D kernels, in plain array ops.

    `W = scale * Q` with `Q` the orthonormal factor of a Gaussian `[max(n, m), min(n, m)]`
    matrix (transposed when `n < m`), `R` with a positive diagonal: Haar-distributed, as
    the sign-corrected QR gives.  Q comes from Gram-Schmidt with one re-orthogonalisation
    pass (orthonormal to float32 rounding).  Why not `jnp.linalg.qr`: under `vmap` on the
    CPU it is a batched LAPACK call that parallelises on XLA's intra-op pool and blocks
    on it; two such calls at once (actor and critic init) wedged the 2-core pool for good.
    """

    def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
        if len(shape) != 2:
            raise ValueError(f"orthogonal init is for 2-D kernels, got shape {tuple(shape)}")
        rows, cols = shape
        m, k = max(rows, cols), min(rows, cols)
        a = jax.random.normal(key, (m, k), jnp.float32)
        columns = jnp.arange(k)

        def add_column(j, q):
            v = a[:, j]
            for _ in range(2):  # classical Gram-Schmidt, twice
                v = v - q @ jnp.where(columns < j, q.T @ v, 0.0)
            return q.at[:, j].set(v / jnp.sqrt(jnp.sum(v * v)))

        q = jax.lax.fori_loop(0, k, add_column, jnp.zeros((m, k), jnp.float32))
        return (scale * (q if rows >= cols else q.T)).astype(dtype)

    return init


def per_column_orthogonal(scale: float = 1.0):
    """Each column `j` of a `[n, m]` kernel is `orthogonal(scale)` of shape `[n, 1]` from `fold_in(key, j)`.

    A column is then a random direction of norm `scale` that depends on `j` alone, not on `m`: FHTD's
    head `v^{j+1}` starts the same whether its program holds 16 heads or 1024 (one orthogonal
    `[64, m]` kernel would give its columns norm `sqrt(64 / m) * scale` once `m > 64`).
    """
    column = orthogonal(scale)

    def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
        if len(shape) != 2:
            raise ValueError(f"per-column orthogonal init is for 2-D kernels, got shape {tuple(shape)}")
        rows, cols = shape
        columns = jax.vmap(lambda j: column(jax.random.fold_in(key, j), (rows, 1))[:, 0])(jnp.arange(cols))
        return columns.T.astype(dtype)

    return init


def _dense(features: int, scale: float, name: str) -> nn.Dense:
    """Orthogonal init with gain `scale`, zero bias (the reference's `layer_init`)."""
    return nn.Dense(features, kernel_init=orthogonal(scale), bias_init=nn.initializers.zeros, name=name)


class Trunk(nn.Module):
    hidden_sizes: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, size in enumerate(self.hidden_sizes):
            x = jnp.tanh(_dense(size, 1.0, f"hidden_{i}")(x))
        return x


class Actor(nn.Module):
    """Gaussian policy: mean `tanh(W h)`, std `softplus(rho)`; a second (aux) head on the same trunk.

    Returns `(mean, std, aux_mean, aux_std)`, each `[..., action_size]`.
    """

    action_size: int
    hidden_sizes: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, obs: jax.Array):
        h = Trunk(self.hidden_sizes, name="trunk")(obs)
        mean = jnp.tanh(_dense(self.action_size, 1e-3, "mean")(h))
        aux_mean = jnp.tanh(_dense(self.action_size, 1e-3, "aux_mean")(h))
        rho = self.param("rho", nn.initializers.zeros, (self.action_size,))
        aux_rho = self.param("aux_rho", nn.initializers.zeros, (self.action_size,))
        std = jnp.broadcast_to(jax.nn.softplus(rho), mean.shape)
        aux_std = jnp.broadcast_to(jax.nn.softplus(aux_rho), mean.shape)
        return mean, std, aux_mean, aux_std


class Critic(nn.Module):
    """Value head `v(s)` and `h_max` FHTD heads (column `j` is `v^{j+1}`) on one trunk.

    Returns `(v [...], heads [..., h_max])`.
    """

    h_max: int = 0
    hidden_sizes: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, obs: jax.Array):
        h = Trunk(self.hidden_sizes, name="trunk")(obs)
        value = _dense(1, 1e-3, "value")(h)[..., 0]
        if self.h_max:
            heads = nn.Dense(self.h_max, kernel_init=per_column_orthogonal(1e-3), bias_init=nn.initializers.zeros,
                             name="fhtd_heads")(h)  # fmt: skip
        else:
            heads = jnp.zeros(value.shape + (0,), value.dtype)
        return value, heads


def gaussian_log_prob(action: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
    """`log N(a; mean, diag(std^2))`, summed over the last axis."""
    z = (action - mean) / std
    return jnp.sum(-0.5 * z * z - jnp.log(std) - 0.5 * LOG_2PI, axis=-1)


def sync_aux_head(actor_params: dict) -> dict:
    """AuxPPO's `theta' <- theta`: the aux head becomes a copy of the main head."""
    params = dict(actor_params["params"])
    params["aux_mean"] = params["mean"]
    params["aux_rho"] = params["rho"]
    return {**actor_params, "params": params}


@struct.dataclass
class Normalizer:
    """Running mean and variance of observations (parallel-count update, as baselines' RunningMeanStd)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, size: int) -> "Normalizer":
        return cls(jnp.zeros(size, jnp.float32), jnp.ones(size, jnp.float32), jnp.asarray(1e-4, jnp.float32))

    def update(self, batch: jax.Array) -> "Normalizer":
        """Adds a batch `[B, size]` of observations (Chan et al.'s combination of moments)."""
        batch_mean = jnp.mean(batch, axis=0)
        batch_var = jnp.var(batch, axis=0)
        batch_count = jnp.asarray(batch.shape[0], jnp.float32)
        delta = batch_mean - self.mean
        total = self.count + batch_count
        mean = self.mean + delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta * delta * self.count * batch_count / total
        return Normalizer(mean, m2 / total, total)

    def normalize(self, obs: jax.Array) -> jax.Array:
        """`clip((x - mean) / sqrt(var + 1e-8), -10, 10)`."""
        shape = (1,) * (obs.ndim - 1) + self.mean.shape
        mean, var = self.mean.reshape(shape), self.var.reshape(shape)
        return jnp.clip((obs - mean) / jnp.sqrt(var + 1e-8), -10.0, 10.0)
