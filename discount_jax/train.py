"""`make_train(static) -> train(hparams, key)`: every iteration of a run in one compiled program (SPEC §3).

One iteration: roll out `K` steps (plus branch successors for TD-Ex), compute
MC returns and advantages once, then `epochs x num_minibatches` updates of the
critic (always) and the actor (unless the KL gate closes).  Iterations are a
`lax.scan`; seeds and grids are `vmap`s of `train` by the caller.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.extend
import jax.numpy as jnp
import optax
from flax import struct
from jax import lax

from discount_jax import config as cfg
from discount_jax import envs, losses, networks, targets
from discount_jax.episodes import EpisodeStats


@struct.dataclass
class TrainState:
    actor_params: Any
    critic_params: Any
    actor_opt: Any
    critic_opt: Any
    normalizer: networks.Normalizer
    env_state: Any  # EnvState with leading axis [num_envs]
    obs: jax.Array  # [num_envs, obs] normalised current observation
    episodes: EpisodeStats
    key: jax.Array
    iteration: jax.Array  # int32 iterations completed
    diverged: jax.Array  # bool: parameters or losses became non-finite
    diverged_at: jax.Array  # int32 iteration of divergence (-1: never)


class Trainer(NamedTuple):
    """The pure pieces of a run, for drivers and tests.

    `init(hp, key) -> state`; `rollout(state, hp) -> (state, batch, key)`;
    `update_step((actor, critic, actor_opt, critic_opt), minibatch, hp)`;
    `learn(state, rolled, batch, key_epochs, hp) -> (state, metrics)` (the update phase);
    `iterate(state, hp) -> (state, metrics)`; `run_iterations(state, hp, n)`;
    `train(hp, key) -> (state, metrics)`.
    """

    static: cfg.StaticConfig
    init: Callable
    rollout: Callable
    update_step: Callable
    learn: Callable
    iterate: Callable
    run_iterations: Callable
    train: Callable


def _optimizers(hp: cfg.HParams):
    # Adam with traced learning rates (optax closes over the array).
    return optax.adam(hp.lr_actor), optax.adam(hp.lr_critic)


def _all_finite(tree) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


@dataclasses.dataclass(frozen=True)
class DtypePacking:
    """Where each leaf `[E, ...]` of a pytree lies in one `[E, F]` array per dtype: shapes only, static.

    `unpack(stack(pack(tree)))` is `stack(tree)` exactly (concatenation and slicing only).  A `scan`
    writes each array it stacks with one dynamic-update-slice per step, which XLA on the GPU runs
    outside its CUDA graphs, asynchronously (a profile of the rollout, BENCHMARKS.md): the
    rollout's six stored outputs (nine with TD-Ex's successors) become two writes per step.
    """

    treedef: Any
    dtypes: tuple[Any, ...]  # the packed arrays' dtypes, in the order of their first leaf
    slots: tuple[tuple[Any, int, tuple[int, ...]], ...]  # per leaf: (dtype, offset in its array, shape after E)

    @classmethod
    def of(cls, tree: Any) -> "DtypePacking":
        """The packing of `tree`'s leaves: arrays, or their shapes and dtypes (as `jax.eval_shape` gives them)."""
        leaves, treedef = jax.tree.flatten(tree)
        widths: dict[Any, int] = {}
        slots = []
        for leaf in leaves:
            slots.append((leaf.dtype, widths.get(leaf.dtype, 0), tuple(leaf.shape[1:])))
            widths[leaf.dtype] = widths.get(leaf.dtype, 0) + math.prod(leaf.shape[1:])
        return cls(treedef, tuple(widths), tuple(slots))

    def pack(self, tree: Any) -> tuple[jax.Array, ...]:
        """One `[E, F]` array per dtype from `tree`, which has the structure and shapes this packing was made of."""
        leaves, treedef = jax.tree.flatten(tree)
        got = [(x.dtype, tuple(x.shape[1:])) for x in leaves]
        if treedef != self.treedef or got != [(dtype, shape) for dtype, _, shape in self.slots]:
            raise ValueError(f"pack: a tree {treedef} of leaves {got}, not the packing's {self.treedef}, {self.slots}")
        n = leaves[0].shape[0]
        group = lambda d: [x.reshape(n, math.prod(x.shape[1:])) for x in leaves if x.dtype == d]
        return tuple(jnp.concatenate(group(d), axis=1) for d in self.dtypes)

    def unpack(self, stacks: tuple[jax.Array, ...]) -> Any:
        """The tree of `[K, E, ...]` leaves from the packed arrays' `[K, E, F]` stacks."""
        by_dtype = dict(zip(self.dtypes, stacks))
        parts = [by_dtype[d][:, :, o : o + math.prod(shape)] for d, o, shape in self.slots]
        leaves = [x.reshape(x.shape[:2] + shape) for x, (_, _, shape) in zip(parts, self.slots)]
        return jax.tree.unflatten(self.treedef, leaves)


def pack_by_dtype(tree: Any) -> tuple[tuple[jax.Array, ...], Callable[[tuple[jax.Array, ...]], Any]]:
    """`tree`'s leaves `[E, ...]` packed, one `[E, F]` array per dtype, and `unpack` for their `[K, E, F]` stacks."""
    packing = DtypePacking.of(tree)
    return packing.pack(tree), packing.unpack


def make_trainer(static: cfg.StaticConfig) -> Trainer:
    """Builds the pure functions of a run for one static configuration."""
    env = static.make_env()
    actor = networks.Actor(env.action_size, static.hidden_sizes)
    critic = networks.Critic(static.h_max, static.hidden_sizes)
    n_envs, n_max = static.num_envs, static.n_max
    batch_env_reset = jax.vmap(env.reset, in_axes=(0, None))
    batch_env_step = jax.vmap(env.step)
    batch_branch = jax.vmap(env.branch)

    def init(hp: cfg.HParams, key: jax.Array) -> TrainState:
        key_actor, key_critic, key_env, key_run = jax.random.split(key, 4)
        env_state = batch_env_reset(jax.random.split(key_env, n_envs), envs.EnvParams.of(hp))
        normalizer = networks.Normalizer.create(env.observation_size).update(env_state.obs)
        dummy = jnp.zeros((env.observation_size,), jnp.float32)
        actor_params = networks.sync_aux_head(actor.init(key_actor, dummy))
        critic_params = critic.init(key_critic, dummy)
        actor_tx, critic_tx = _optimizers(hp)
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt=actor_tx.init(actor_params),
            critic_opt=critic_tx.init(critic_params),
            normalizer=normalizer,
            env_state=env_state,
            obs=normalizer.normalize(env_state.obs),
            episodes=EpisodeStats.create(n_envs, static.episode_window),
            key=key_run,
            iteration=jnp.zeros((), jnp.int32),
            diverged=jnp.zeros((), bool),
            diverged_at=jnp.full((), -1, jnp.int32),
        )

    def rollout_step(carry, _, hp: cfg.HParams, actor_params):
        env_state, obs, normalizer, episodes, key = carry
        key_action, key_extra, key = jax.random.split(key, 3)
        mean, std, _, _ = actor.apply(actor_params, obs)
        action = mean + std * jax.random.normal(key_action, mean.shape)
        log_prob = networks.gaussian_log_prob(action, mean, std)
        nxt = batch_env_step(env_state, action)
        normalizer = normalizer.update(nxt.obs)
        next_obs = normalizer.normalize(nxt.obs)
        if n_max:
            # Successors take actions of pi(.|S_t), from S_t (paper) or from the state after the main step
            # with t = 0 (reference).  [choice] They are normalised with the statistics S_{t+1} is normalised
            # with, as in the reference, so every term of the TD-Ex average sees one normalisation; they
            # never update the statistics.
            noise = jax.random.normal(key_extra, (n_envs, n_max, env.action_size))
            origin = env.branch_origin(env_state, nxt, hp.td_ex_branch == cfg.REFERENCE_BRANCH)
            successors = batch_branch(origin, mean[:, None] + std[:, None] * noise)
            extra = (successors.reward, 1.0 - successors.done, normalizer.normalize(successors.obs))
        else:
            empty = jnp.zeros((n_envs, 0), jnp.float32)
            extra = (empty, empty, jnp.zeros((n_envs, 0, env.observation_size), jnp.float32))
        episodes = episodes.update(nxt.raw_reward, nxt.reward, nxt.done, env_state.t, hp.gamma)
        stored = (obs, action, log_prob, nxt.reward, 1.0 - nxt.done, env_state.t) + extra
        return (nxt, next_obs, normalizer, episodes, key), stored

    def make_batch(state: TrainState, hp: cfg.HParams, stored) -> losses.Transitions:
        """Targets and advantages computed once per iteration, flattened to `[K * num_envs]`.

        `A_t = GAE(delta_t(g))`, `delta_t(g) = R' + g m_t v(S_{t+1}) - v(S_t)` with `g` the run's
        `advantage_discount`, and `v = v^H` (head `H`) for the FHTD critic target; `G_t` the MC return.
        """
        obs, action, log_prob, reward, mask, t, extra_reward, extra_mask, extra_obs = stored
        all_obs = jnp.concatenate([obs, state.obs[None]], axis=0)  # [K + 1, E, obs]
        value, heads = critic.apply(state.critic_params, all_obs)
        mc_return = targets.mc_returns(reward, mask, value[-1], hp.gamma_critic)
        horizon_value = targets.advantage_value(hp.critic_target, value, heads, hp.horizon)  # FHTD: head H
        adv_gamma = hp.advantage_discount  # the row's: 1 for TD-Ex and FHTD, gamma_critic for the others
        delta = targets.td_errors(reward, mask, horizon_value[:-1], horizon_value[1:], adv_gamma)
        advantage = targets.normalize_advantages(targets.gae(delta, mask, adv_gamma, hp.gae_lambda))
        flat = lambda x: x.reshape((static.batch_size,) + x.shape[2:])
        return losses.Transitions(
            obs=flat(obs), action=flat(action), log_prob=flat(log_prob), reward=flat(reward), mask=flat(mask),
            next_obs=flat(all_obs[1:]), t=flat(t), mc_return=flat(mc_return), advantage=flat(advantage),
            extra_reward=flat(extra_reward), extra_mask=flat(extra_mask), extra_next_obs=flat(extra_obs),
        )  # fmt: skip

    def update_step(carry, minibatch: losses.Transitions, hp: cfg.HParams):
        actor_params, critic_params, actor_opt, critic_opt = carry
        actor_tx, critic_tx = _optimizers(hp)
        (c_loss, _), c_grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(
            critic_params, critic.apply, minibatch, hp
        )
        c_updates, critic_opt = critic_tx.update(c_grads, critic_opt, critic_params)
        critic_params = optax.apply_updates(critic_params, c_updates)
        (a_loss, kl), a_grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
            actor_params, actor.apply, minibatch, hp
        )
        a_updates, new_actor_opt = actor_tx.update(a_grads, actor_opt, actor_params)
        new_actor_params = optax.apply_updates(actor_params, a_updates)
        skip = kl > hp.kl_threshold  # the KL gate stops the actor, never the critic
        keep = lambda old, new: jax.tree.map(lambda o, n: jnp.where(skip, o, n), old, new)
        carry = (keep(actor_params, new_actor_params), critic_params, keep(actor_opt, new_actor_opt), critic_opt)
        return carry, (c_loss, a_loss, kl, skip.astype(jnp.float32))

    def epoch(carry, key, hp: cfg.HParams, batch: losses.Transitions):
        order = jax.random.permutation(key, static.batch_size)
        shape = (static.num_minibatches, static.minibatch_size)
        shuffled = jax.tree.map(lambda x: x[order].reshape(shape + x.shape[1:]), batch)
        return lax.scan(lambda c, mb: update_step(c, mb, hp), carry, shuffled)

    def rollout(state: TrainState, hp: cfg.HParams) -> tuple[TrainState, losses.Transitions, jax.Array]:
        """Syncs the aux head, rolls out `K` steps, and builds the batch; returns the epochs' key too."""
        key_rollout, key_epochs, key = jax.random.split(state.key, 3)
        actor_params = networks.sync_aux_head(state.actor_params)  # AuxPPO: theta' <- theta
        carry = (state.env_state, state.obs, state.normalizer, state.episodes, key_rollout)
        # The stored outputs' layout, from their shapes in a trace of one step made before the scan.  The scan's
        # body replays that trace instead of tracing the env's step again (tracing an MJX step takes seconds).
        one_step = lambda c, h, p: rollout_step(c, None, h, p)
        traced, shapes = jax.make_jaxpr(one_step, return_shape=True)(carry, hp, actor_params)
        packing, out_tree = DtypePacking.of(shapes[1]), jax.tree.structure(shapes)

        def step(c, _):
            flat = jax.extend.core.jaxpr_as_fun(traced)(*jax.tree.leaves((c, hp, actor_params)))
            c, stored = jax.tree.unflatten(out_tree, flat)
            return c, packing.pack(stored)

        (env_state, obs, normalizer, episodes, _), packed = lax.scan(step, carry, None, static.rollout_length)
        stored = packing.unpack(packed)
        rolled = state.replace(
            actor_params=actor_params, env_state=env_state, obs=obs, normalizer=normalizer, episodes=episodes, key=key
        )
        return rolled, make_batch(rolled, hp, stored), key_epochs

    def iterate(state: TrainState, hp: cfg.HParams) -> tuple[TrainState, dict]:
        """One iteration: rollout, then `epochs x num_minibatches` updates; per-iteration metrics."""
        rolled, batch, key_epochs = rollout(state, hp)
        return learn(state, rolled, batch, key_epochs, hp)

    def learn(
        state: TrainState, rolled: TrainState, batch: losses.Transitions, key_epochs: jax.Array, hp: cfg.HParams
    ) -> tuple[TrainState, dict]:
        """The update phase: `epochs x num_minibatches` updates of `rolled` on `batch` (`state`: before rollout)."""
        params = (rolled.actor_params, rolled.critic_params, rolled.actor_opt, rolled.critic_opt)
        epoch_keys = jax.random.split(key_epochs, static.epochs)
        params, (c_loss, a_loss, kl, skipped) = lax.scan(lambda c, k: epoch(c, k, hp, batch), params, epoch_keys)
        finite = _all_finite(params) & jnp.all(jnp.isfinite(c_loss)) & jnp.all(jnp.isfinite(a_loss))
        diverged = state.diverged | ~finite
        # A diverged run keeps its last finite parameters and stops updating; other runs are unaffected.
        old = (state.actor_params, state.critic_params, state.actor_opt, state.critic_opt)
        params = jax.tree.map(lambda o, n: jnp.where(diverged, o, n), old, params)
        iteration = state.iteration + 1
        new_state = rolled.replace(
            actor_params=params[0], critic_params=params[1], actor_opt=params[2], critic_opt=params[3],
            iteration=iteration, diverged=diverged,
            diverged_at=jnp.where(diverged & ~state.diverged, state.iteration, state.diverged_at),
        )  # fmt: skip
        metrics = {
            "env_steps": iteration * static.batch_size,
            **rolled.episodes.summary(static.metric_window),
            "critic_loss": jnp.mean(c_loss),
            "actor_loss": jnp.mean(a_loss),
            "approx_kl": jnp.mean(kl),
            "actor_skip_fraction": jnp.mean(skipped),
            "diverged": diverged,
        }
        return new_state, metrics

    def run_iterations(state: TrainState, hp: cfg.HParams, num_iterations: int) -> tuple[TrainState, dict]:
        """`num_iterations` iterations as one scan; metrics have a leading `[num_iterations]` axis."""
        return lax.scan(lambda s, _: iterate(s, hp), state, None, num_iterations)

    def train(hp: cfg.HParams, key: jax.Array) -> tuple[TrainState, dict]:
        """The whole run: `init` then every iteration in one scan."""
        return run_iterations(init(hp, key), hp, static.num_iterations)

    return Trainer(static, init, rollout, update_step, learn, iterate, run_iterations, train)


def chunk_length(num_iterations: int, wanted: int) -> int:
    """The largest divisor of `num_iterations` not above `wanted`: one compiled chunk length for the whole run."""
    return max(d for d in range(1, min(wanted, num_iterations) + 1) if num_iterations % d == 0)


def make_train(static: cfg.StaticConfig) -> Callable[[cfg.HParams, jax.Array], tuple[TrainState, dict]]:
    """A pure `train(hparams, key) -> (state, metrics)`; `jit(vmap(vmap(train, (None, 0)), (0, None)))` sweeps.

    Check a grid with `check_hparams(hp, static)` before calling it: inside
    `jit` the values are traced and cannot be validated.
    """
    return make_trainer(static).train
