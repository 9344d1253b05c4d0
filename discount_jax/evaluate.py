"""`make_evaluator(static) -> evaluate(train_state, key)`: the deterministic policy's return, as Brax counts it.

Brax's evaluator (`brax.training.acting.Evaluator` with `deterministic_eval=True`) runs `num_eval_envs`
envs from fresh starts for `episode_length` steps and sums each env's reward until that env's first
episode ends; its env auto-resets, so what comes after the first end is masked.  `evaluate` computes the
same for our trainer's policy.  For env `i` of `num_envs`, with `T = episode_length`:

    a_t   = mean(normalize(s_t))                       the actor's mean action, no sampling
    R_i   = sum_{t=0}^{T-1} alive_t * r_{t+1}           r: the task's original reward (`raw_reward`)
    L_i   = sum_{t=0}^{T-1} alive_t                     steps of the first episode, at most T
    alive_0 = 1,  alive_{t+1} = alive_t * (1 - done_{t+1})

`normalize` is the train state's observation normaliser, read and never updated; `done` is the env's
terminal (a natural termination or the time limit).  The reward is the original one also on a flipped
task: the flip changes what the agent learns from, not what is reported.  The action goes to the env as
it is: the env clips it to the action range itself (`Env.transition`), and the actor's mean is
tanh-bounded anyway.  Only the first episode counts, so the envs step with `Env.transition`, the step
without its auto-reset: no reset is computed, and what an env does after its end is masked (a `where`,
so not even a non-finite value there reaches the sums).  The first episode is the one `Env.step` gives.

`evaluate` is pure and jittable (a `lax.scan` over the steps of a `vmap` over the envs).  For a batch
of runs (seeds), `vmap(evaluate)(train_states, keys)`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax import lax

from discount_jax import config as cfg
from discount_jax import networks
from discount_jax.checks import check_int

DEFAULT_NUM_ENVS = 128  # Brax's `num_eval_envs`
DEFAULT_EPISODE_LENGTH = 1000  # Brax's `episode_length` for its MuJoCo tasks; our time limit


def eval_static(static: cfg.StaticConfig, num_envs: int) -> cfg.StaticConfig:
    """`static` with the shapes of an evaluation: `num_envs` envs per run, no TD-Ex successors, no start pool.

    The env it makes is the training env's (task, backend, physics options, action clip, time limit); on
    MuJoCo Warp it is sized for `warp_runs x num_envs` worlds, the evaluation of every run at once.  No
    start pool: an evaluation never resets (the pool holds the starts of later episodes).
    """
    return dataclasses.replace(static, num_envs=num_envs, rollout_length=1, total_steps=num_envs,
                               num_minibatches=1, n_max=0, env=static.env.replace(start_pool=0))  # fmt: skip


def make_evaluator(
    static: cfg.StaticConfig,
    *,
    num_envs: int = DEFAULT_NUM_ENVS,
    episode_length: int = DEFAULT_EPISODE_LENGTH,
) -> Callable[[Any, jax.Array], dict[str, jax.Array]]:
    """`evaluate(train_state, key) -> metrics` for the runs of `static` (definition in the module docstring).

    `train_state` is a `train.TrainState` (only `actor_params` and `normalizer` are read); `key` draws the
    envs' starts (env `i` resets from `split(key, num_envs)[i]`), so a fixed key gives a fixed result.
    Returns `mean_return` and `std_return` (population std over the envs, as Brax's `np.std`),
    `mean_length`, and per env `returns` and `lengths` `[num_envs]`.
    """
    check_int("num_envs", num_envs, minimum=1)
    check_int("episode_length", episode_length, minimum=1)
    env = eval_static(static, num_envs).make_env()
    actor = networks.Actor(env.action_size, static.hidden_sizes)
    batch_reset = jax.vmap(env.reset)
    batch_transition = jax.vmap(env.transition)

    def evaluate(train_state: Any, key: jax.Array) -> dict[str, jax.Array]:
        normalizer: networks.Normalizer = train_state.normalizer
        actor_params = train_state.actor_params
        key_starts = key
        env_state = batch_reset(jax.random.split(key_starts, num_envs))

        def step(carry, _):
            env_state, alive, total, length = carry
            mean = actor.apply(actor_params, normalizer.normalize(env_state.obs))[0]
            nxt = batch_transition(env_state, mean)
            total = total + jnp.where(alive > 0.0, nxt.raw_reward, 0.0)
            length = length + alive
            alive = alive * (1.0 - nxt.done)
            return (nxt, alive, total, length), None

        ones, zeros = jnp.ones((num_envs,), jnp.float32), jnp.zeros((num_envs,), jnp.float32)
        (_, _, returns, lengths), _ = lax.scan(step, (env_state, ones, zeros, zeros), None, episode_length)
        return {
            "mean_return": jnp.mean(returns),
            "std_return": jnp.std(returns),
            "mean_length": jnp.mean(lengths),
            "returns": returns,
            "lengths": lengths,
        }

    return evaluate
