"""The paper's transforms of a task's transition, as small pure functions that `Env.transition` folds (SPEC §1).

A transform is the identity on everything but what it changes, through any of four methods:

- `action(a)`: the action the task is given (the action clip);
- `observe(obs, t)`: the observation of a state at step `t` of its episode, built from the task's
  (the time feature appends `t / 1000`); `observation_size(n)` is its size from the task's `n`;
- `retime(obs, t)`: an observation made again for another `t` (TD-Ex's reference branch restarts the
  time at 0): the time feature writes its own entry, at the index it was appended at, so a transform that
  appends after it leaves TD-Ex alone;
- `transition(before, after)`: the transition from `before` (`S_t`) to `after` (`S_{t+1}` as the task
  stepped it: the task's reward as `reward` and `raw_reward`, its natural terminal as `done`, `t + 1`):
  the reward flip, the time limit.

`of(task, config)` is the env's tuple, in the order SPEC §1 applies them: the action clip (where
`config.clip_actions`), the reward flip, the time limit, the time feature.  The action's units are the
task's (`EnvConfig.action_units`: its range, and what its step hands Brax, are in them), so the clip
clips to the range in the units the policy acts in.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

TIME_FEATURE_SCALE = 1000.0


@dataclasses.dataclass(frozen=True, eq=False)
class Transform:
    """A transform that changes nothing: each method is the identity (subclasses override theirs)."""

    def action(self, action: jax.Array) -> jax.Array:
        return action

    def observation_size(self, size: int) -> int:
        return size

    def observe(self, obs: jax.Array, t: jax.Array) -> jax.Array:
        return obs

    def retime(self, obs: jax.Array, t: jax.Array) -> jax.Array:
        return obs

    def transition(self, before: Any, after: Any) -> Any:
        return after


@dataclasses.dataclass(frozen=True, eq=False)
class ActionClip(Transform):
    """`a <- clip(a, low, high)`, the task's action range, before the task sees it: every Brax task computes
    its control cost from the action it is given, so an unclipped action would pay for, and on a flipped
    task earn, noise with no physical effect."""

    low: np.ndarray
    high: np.ndarray

    def action(self, action: jax.Array) -> jax.Array:
        return jnp.clip(action, jnp.asarray(self.low), jnp.asarray(self.high))


def flipped_reward(raw_reward: jax.Array, t: jax.Array, flip_t0: jax.Array) -> jax.Array:
    """`r'(s, t) = r(s)` for `t <= t0`, `-r(s)` for `t > t0`."""
    return jnp.where(t > flip_t0, -raw_reward, raw_reward)


@dataclasses.dataclass(frozen=True, eq=False)
class RewardFlip(Transform):
    """`r' = r` if `t <= t0` else `-r`, with `t` the step the action was taken at and `t0` the run's
    (`EnvParams.flip_t0`, traced: a vmapped grid has one per run; `NO_FLIP` flips no step)."""

    def transition(self, before: Any, after: Any) -> Any:
        return after.replace(reward=flipped_reward(after.raw_reward, before.t, before.params.flip_t0))


@dataclasses.dataclass(frozen=True, eq=False)
class TimeLimit(Transform):
    """`terminal = natural_terminal or t + 1 >= limit`: a true terminal, since time is in the observation."""

    limit: int

    def transition(self, before: Any, after: Any) -> Any:
        return after.replace(done=jnp.maximum(after.done, (after.t >= self.limit).astype(jnp.float32)))


def time_feature(t: jax.Array, dtype: Any) -> jax.Array:
    """The time feature of step `t`: `t / 1000`."""
    return (t / TIME_FEATURE_SCALE).astype(dtype)


def with_time_feature(task_obs: jax.Array, t: jax.Array) -> jax.Array:
    """Appends `t / 1000` to the observation."""
    return jnp.concatenate([task_obs, time_feature(t, task_obs.dtype)[None]])


@dataclasses.dataclass(frozen=True, eq=False)
class TimeFeature(Transform):
    """`obs = [obs, t / 1000]`, the feature at `index` (the size of the observation it is appended to)."""

    index: int

    def observation_size(self, size: int) -> int:
        return size + 1

    def observe(self, obs: jax.Array, t: jax.Array) -> jax.Array:
        if obs.shape[-1] != self.index:
            raise ValueError(f"the time feature goes at index {self.index}, but the observation it is appended "
                             f"to has {obs.shape[-1]} entries")  # fmt: skip
        return with_time_feature(obs, t)

    def retime(self, obs: jax.Array, t: jax.Array) -> jax.Array:
        """`obs` (any leading batch axes, `t` with them) with its time feature that of step `t`."""
        return obs.at[..., self.index].set(time_feature(t, obs.dtype))


def of(task: Any, config: Any) -> tuple[Transform, ...]:
    """The transforms of an env of `task` built from the resolved `config` (`EnvConfig`), in SPEC §1's order."""
    clip = (ActionClip(task.action_low, task.action_high),) if config.clip_actions else ()
    return (*clip, RewardFlip(), TimeLimit(config.time_limit), TimeFeature(task.observation_size))
