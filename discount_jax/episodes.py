"""Episode statistics kept inside the program (SPEC §5): running sums and a ring of finished episodes.

Nothing per step leaves the program: each iteration reports the mean over the
`metric_window` (10) most recent finished episodes, and over the whole ring
(`episode_window`, 100) for learning-rate selection.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from discount_jax import targets

# Columns of the ring, in order.
FIELDS = (
    "episode_return",
    "episode_discounted_return",
    "episode_return_learning",
    "episode_discounted_return_learning",
    "episode_length",
)


@struct.dataclass
class EpisodeStats:
    running: jax.Array  # [num_envs, 5] sums of the episodes in progress (length as the last column)
    ring: jax.Array  # [window, 5] the most recent finished episodes
    head: jax.Array  # int32 next ring slot
    count: jax.Array  # int32 finished episodes so far

    @classmethod
    def create(cls, num_envs: int, window: int) -> "EpisodeStats":
        return cls(
            running=jnp.zeros((num_envs, len(FIELDS)), jnp.float32),
            ring=jnp.zeros((window, len(FIELDS)), jnp.float32),
            head=jnp.zeros((), jnp.int32),
            count=jnp.zeros((), jnp.int32),
        )

    def update(self, raw_reward, reward, done, t, gamma) -> "EpisodeStats":
        """Adds one step per env (`[num_envs]` arrays; `t` is the step the action was taken at).

        Discounted returns are `sum_k gamma^k R_{k+1}` in the episode's own time.
        Episodes finishing at the same step enter the ring in env order.
        """
        discount = targets.discount_weights(t, gamma)
        step = jnp.stack([raw_reward, discount * raw_reward, reward, discount * reward, jnp.ones_like(reward)], -1)
        running = self.running + step
        finished = done > 0.5
        window = self.ring.shape[0]
        slot = self.head + jnp.cumsum(finished.astype(jnp.int32)) - 1
        # Unfinished envs write to an out-of-range slot, which `drop` discards.
        slot = jnp.where(finished, slot % window, window)
        ring = self.ring.at[slot].set(running, mode="drop")
        n_finished = jnp.sum(finished.astype(jnp.int32))
        return EpisodeStats(
            running=jnp.where(finished[:, None], 0.0, running),
            ring=ring,
            head=(self.head + n_finished) % window,
            count=self.count + n_finished,
        )

    def recent_mean(self, n: int) -> jax.Array:
        """Mean of each field over the `n` most recent finished episodes (NaN before the first)."""
        window = self.ring.shape[0]
        k = jnp.arange(n)
        rows = self.ring[(self.head - 1 - k) % window]
        valid = (k < jnp.minimum(self.count, window)).astype(jnp.float32)[:, None]
        total = jnp.sum(rows * valid, axis=0)
        n_valid = jnp.sum(valid)
        return jnp.where(n_valid > 0, total / jnp.maximum(n_valid, 1.0), jnp.nan)

    def summary(self, metric_window: int) -> dict[str, jax.Array]:
        recent = self.recent_mean(metric_window)
        selection = self.recent_mean(self.ring.shape[0])
        out = {name: recent[i] for i, name in enumerate(FIELDS)}
        # Learning-rate selection: the mean over the whole ring (the last `episode_window` episodes).
        out["selection_return"] = selection[0]
        out["selection_discounted_return"] = selection[1]
        out["episodes_completed"] = self.count
        return out
