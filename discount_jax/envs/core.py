"""The env core: a task wrapped by the paper's transforms, as pure functions (SPEC §1).

An environment here is a frozen object holding only static things (the task, its resolved `EnvConfig`, the
transforms and the reset scheme that config gives); everything that changes lives in an explicit `EnvState`
pytree, so `reset`, `step` and `branch` are pure, jittable and vmappable.  What a run may set differently
from another run of the same program, today the flip step `t0`, is one `EnvParams` pytree given to `reset`
and held in the state (traced: a vmapped grid has one per run).  One `step` applies, in order:

1. the action clip  `a <- clip(a, low, high)` to the task's action range before the task
   sees it (the reference clips to the action space; `clip_actions=False` opts out).  The range is
   the one the task's controls correspond to (`brax_action_range`): MuJoCo's control range
   in the reference's action units (the default: +-0.4 on the humanoids, as Gym's), or, in
   Brax's, [-1, 1] for the humanoids, which rescale [-1, 1] onto theirs;
2. the task's own dynamics `(s, a) -> (s', r, natural_terminal)` (a humanoid in the
   reference's units hands Brax `a / 0.4`, so its control is `a`: `BraxTask.brax_action`);
3. the reward flip   `r' = r` if `t <= t0` else `-r`, with `t` the step at
   which the action was taken and `t0` the run's `EnvParams.flip_t0`;
4. the time limit    `terminal = natural_terminal or t + 1 >= time_limit`
   (a true terminal because time is in the observation);
5. the time feature  `obs = [task_obs, t / 1000]`;
6. auto-reset        after a terminal the next state is a *fresh* random
   reset: episode `e` of an env starts from `reset(fold_in(key, e))`, a key
   of its own (never a start state used twice), computed only for the envs
   whose episode ended, in packed rounds (`resets.MaskedReset`), or with
   `start_pool=P` drawn ahead, P per env, all envs at once
   (`resets.StartPool`); which of the two is chosen when the env is built.

1 and 3-5 are the env's `transforms` (`transforms.py`), which `transition` folds over the task's step.
`branch(state, actions)` applies 1-5 (no auto-reset) for N actions from the
same state `S_t`, leaving the main state untouched: PPO-TD-Ex's "reset the
simulator to S_t" is a `vmap` of the transition with the state broadcast.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from discount_jax.checks import check_int
from discount_jax.envs import resets, transforms
from discount_jax.envs.config import EnvConfig
from discount_jax.envs.tasks import Task

FLIP_THRESHOLD = 0.05
# How an episode's start state is drawn (recorded by sweeps, which resume only under the same scheme).
START_SCHEME = "episode e from fold_in(key, e)"
# "No flip" is a t0 no episode step can exceed; an int32 so it can be traced.
NO_FLIP = int(jnp.iinfo(jnp.int32).max)


@struct.dataclass
class EnvParams:
    """What a run sets of its env, traced (a vmapped grid holds one per run): given to `reset`, held in `EnvState`.

    Each field is also a hyper-parameter of the same name (`HParams`), from which `of` takes it.  A field is a
    leaf of the train state a sweep saves (`checkpoints.py`), so a new one is a new layout of its checkpoints.
    """

    flip_t0: jax.Array  # int32 flip step t0 (NO_FLIP: no flip)

    @classmethod
    def create(cls, flip_t0: int | None = None) -> "EnvParams":
        """Parameters from readable values, validated: `flip_t0=None` is no flip."""
        return cls(flip_t0=resolve_flip_t0(flip_t0))

    @classmethod
    def of(cls, values: Any) -> "EnvParams":
        """The env's parameters among `values`' attributes (a run's or a grid's `HParams`), each by its name."""
        return cls(**{name: getattr(values, name) for name in ENV_PARAM_FIELDS})

    def arrays(self) -> "EnvParams":
        """The parameters as the arrays the state holds (int32)."""
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.int32), self)


ENV_PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(EnvParams))


@struct.dataclass
class EnvState:
    """State of one wrapped environment.

    `obs`, `t` describe the current state `S_t` (after any auto-reset);
    `reward`, `raw_reward`, `done` describe the transition that led here.
    The fields' order is the order of a saved checkpoint's leaves (`checkpoints.py`): keep it.
    """

    sim: Any  # the task's own state (Brax `State` or the probe's state)
    obs: jax.Array  # [obs_size] the task's observation through the transforms (the time feature last)
    reward: jax.Array  # learning reward r' of the last transition
    raw_reward: jax.Array  # the task's reward r of the last transition
    done: jax.Array  # 1.0 if the last transition was terminal (m = 1 - done)
    t: jax.Array  # int32 step count of `obs` inside its episode (0 at reset)
    params: EnvParams  # the run's env parameters (`EnvParams`)
    key: jax.Array  # the env's reset key: episode e starts from `fold_in(key, e)`
    episode: jax.Array  # int32 index of the current episode (0 from `reset`)
    # With a start pool (`EnvConfig(start_pool=P)`): the starts of the env's next P episodes
    # (`resets.Pool`); with masked resets none.
    pool: resets.Pool | None = None

    def without_pool(self) -> "EnvState":
        """The state without its pool: what a state that never resets (TD-Ex's successors) carries."""
        return self.replace(pool=None)


def flip_step(gamma: float) -> int:
    """The default flip step `t0 = min{t : gamma**t < 0.05}` (SPEC §1).

    Computed exactly in Python floats: 0.99 -> 299, 0.995 -> 598, 0.9 -> 29.
    """
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma < 1.0:
        raise ValueError(f"flip_step: gamma must be a number in the open interval (0, 1), got {gamma!r}")
    t = max(0, int(math.floor(math.log(FLIP_THRESHOLD) / math.log(gamma))))
    while gamma**t >= FLIP_THRESHOLD:  # correct for floating error in the log ratio
        t += 1
    while t > 0 and gamma ** (t - 1) < FLIP_THRESHOLD:
        t -= 1
    return t


# How a flip step follows from gamma [choice]: "paper" is `flip_step`, "reference" `reference_flip_step`.
FLIP_RULES = ("paper", "reference")


def reference_flip_step(gamma: float) -> int:
    """The reference code's flip step: it keeps `r` while `t < int(log 0.05 / log gamma)`, so `t0` is one less.

    Two steps before the paper's `flip_step` at each of the paper's gammas (0.99: 297 against 299).
    """
    flip_step(gamma)  # the same check of gamma
    t0 = int(math.log(FLIP_THRESHOLD) / math.log(gamma)) - 1
    if t0 < 0:
        raise ValueError(f"reference_flip_step: gamma = {gamma!r} flips every step (t0 < 0); use a gamma above 0.05")
    return t0


def flip_step_by_rule(gamma: float, rule: str) -> int:
    """`t0` for `gamma` under one of `FLIP_RULES`."""
    if rule not in FLIP_RULES:
        raise ValueError(f"unknown flip rule {rule!r}; allowed: {', '.join(FLIP_RULES)}")
    return flip_step(gamma) if rule == "paper" else reference_flip_step(gamma)


def resolve_flip_t0(flip_t0: int | None) -> int:
    """Validates a flip step given by the user; `None` means no flip."""
    if flip_t0 is None:
        return NO_FLIP
    return check_int("flip_t0", flip_t0, minimum=0, allowed="or None: no flip")


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """A task wrapped by its config's transforms (`transforms.of`: action clip, reward flip, time limit, time
    feature) and auto-reset.

    `config` is the `EnvConfig` the env is built from, resolved for the task (`EnvConfig.resolved`), and
    `params` the `EnvParams` a `reset` without its own uses.  The config gives the `transforms` that
    `transition` folds and the reset scheme, `starts` (`resets.scheme`): where an episode ended, its next
    start is computed there (`MaskedReset`) or taken from the env's pool (`StartPool`).  Warp's worlds share
    a contact buffer that each step rebuilds, so every per-env operation goes through the task's
    `per_world` / `with_shared` (identities for other tasks) and leaves it alone.
    """

    task_name: str
    task: Task
    config: EnvConfig
    params: EnvParams = dataclasses.field(default_factory=EnvParams.create)
    transforms: tuple[transforms.Transform, ...] = dataclasses.field(init=False)
    starts: resets.MaskedReset | resets.StartPool = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        if self.config.start_pool is None:
            raise ValueError(f"{self.task_name}: an Env takes its config resolved for its task (start_pool "
                             "resolved from None: EnvConfig.resolved, or make_env)")  # fmt: skip
        object.__setattr__(self, "transforms", transforms.of(self.task, self.config))
        object.__setattr__(self, "starts", resets.scheme(self.config.start_pool))

    @property
    def observation_size(self) -> int:
        size = self.task.observation_size
        for transform in self.transforms:
            size = transform.observation_size(size)
        return size

    @property
    def action_size(self) -> int:
        return self.task.action_size

    @property
    def time_limit(self) -> int:
        return self.config.time_limit

    @property
    def clip_actions(self) -> bool:
        return self.config.clip_actions

    @property
    def start_pool(self) -> int:
        """The episode starts each env holds (0: none, masked resets)."""
        return self.starts.size

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> EnvState:
        """A fresh start state `S_0` (episode 0 of `key`); `params` (may be traced) replace the env's `params`."""
        params = (self.params if params is None else params).arrays()
        episode = jnp.zeros((), jnp.int32)
        sim, obs, t = self.start(key, episode)
        zero = jnp.zeros((), jnp.float32)
        pool = self.starts.initial(self.draw, key, episode)
        return EnvState(sim=sim, obs=obs, reward=zero, raw_reward=zero, done=zero, t=t, params=params, key=key,
                        episode=episode, pool=pool)  # fmt: skip

    def start(self, key: jax.Array, episode: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        """The start state `(sim, obs, t)` of episode `episode` of the env with reset key `key`."""
        sim = self.task.reset(jax.random.fold_in(key, episode))
        t = jnp.zeros((), jnp.int32)
        return sim, self.observe(self.task.observe(sim), t), t

    def observe(self, task_obs: jax.Array, t: jax.Array) -> jax.Array:
        """The observation of a state at step `t` whose task observation is `task_obs` (the transforms')."""
        for transform in self.transforms:
            task_obs = transform.observe(task_obs, t)
        return task_obs

    def at_time(self, state: EnvState, t: jax.Array) -> EnvState:
        """`state` (any leading batch axes) as if at step `t` of its episode: `t` and the observation's time."""
        obs = state.obs
        for transform in self.transforms:
            obs = transform.retime(obs, t)
        return state.replace(t=t, obs=obs)

    def _check_action(self, action: jax.Array, batch_dims: int) -> None:
        want = (self.action_size,)
        got = tuple(jnp.shape(action))
        if len(got) != batch_dims + 1 or got[batch_dims:] != want:
            shape = "[N, action_size]" if batch_dims else "[action_size]"
            raise ValueError(
                f"{self.task_name}: actions must have shape {shape} with action_size={self.action_size}, got {got}"
            )

    def clip(self, action: jax.Array) -> jax.Array:
        """The action the task sees: `clip(a, low, high)` to its action range (unchanged with `clip_actions=False`)."""
        for transform in self.transforms:
            action = transform.action(action)
        return action

    def transition(self, state: EnvState, action: jax.Array) -> EnvState:
        """One step from `S_t` without auto-reset: `(S_{t+1}, R'_{t+1}, R_{t+1}, terminal)`.

        The task steps with the transforms' action (`clip`), and each transform then has its say on the
        transition, in order; the caller keeps the action it sampled (the policy's log-probability is of
        the unclipped sample, as in the reference).
        """
        self._check_action(action, 0)
        sim, task_obs, raw_reward, natural = self.task.step(state.sim, self.clip(action))
        t_next = state.t + 1
        raw_reward = raw_reward.astype(jnp.float32)
        nxt = state.replace(sim=sim, obs=self.observe(task_obs, t_next), reward=raw_reward, raw_reward=raw_reward,
                            done=natural.astype(jnp.float32), t=t_next)  # fmt: skip
        for transform in self.transforms:
            nxt = transform.transition(state, nxt)
        return nxt

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """`transition`, then, if it was terminal, the start of the next episode `e`: `start(key, e)`.

        The env's reset scheme (`starts`) gives it: computed only where an episode ended, also in a
        vmapped batch (`resets.MaskedReset`), or taken from the env's pool, every env's pool refilled
        with its next P starts when any env of the batch has used its last (`resets.StartPool`).  Either
        way its value is `start(key, e)` (to float rounding: a batch of another width may compile
        differently).
        """
        nxt = self.transition(state, action)
        done = self.task.within_worlds(nxt.done, "step")
        episode = state.episode + (done > 0.5).astype(jnp.int32)
        current = (nxt.sim, nxt.obs, nxt.t)
        fresh, pool = self.starts.next_start(self.draw, done, episode, state.key, state.pool,
                                             self.task.per_world(current))  # fmt: skip
        sim, obs, t = self.task.with_shared(fresh, current)
        return nxt.replace(sim=sim, obs=obs, t=t, episode=episode, pool=pool)

    def draw(self, episode: jax.Array, key: jax.Array) -> Any:
        """`start(key, episode)` without warp's shared fields: what a reset or a pool holds per env (the
        `draw` that the reset scheme, `starts`, takes)."""
        return self.task.per_world(self.start(key, episode))

    def branch_origin(self, state_t: EnvState, state_tp1: EnvState, from_reference: jax.Array) -> EnvState:
        """The state PPO-TD-Ex's successors start from (any leading batch axes, a traced switch), without a pool.

        The paper: `S_t`, the state the main action was taken in.  [choice] The reference
        (`from_reference`): the state after the main step, i.e. `S_{t+1}` or, when that step ended
        the episode, the next episode's start, with `t = 0` (its oracle's `set_state` restarts the
        time-limit counter): the time feature reads 0, the time limit is a full episode away and
        the flip (`t > t0`) is off.  Successors never reset, so neither state brings its pool.  The switch
        selects the per-world fields only: on warp the contact buffer all worlds share stays the one of `S_t`
        (a select with a per-run switch would give it a run axis; each step's collision rebuilds it anyway).
        """
        paper, reference = state_t.without_pool(), state_tp1.without_pool()
        reference = self.at_time(reference, jnp.zeros_like(reference.t))
        chosen = jax.tree.map(lambda p, r: jnp.where(from_reference, r, p), self.task.per_world(paper),
                              self.task.per_world(reference))  # fmt: skip
        return self.task.with_shared(chosen, paper)

    def branch(self, state: EnvState, actions: jax.Array) -> EnvState:
        """N successors of `S_t` (same `t`), one per row of `actions` [N, action_size].

        Successors do not auto-reset; the main `state` is not changed (it is an
        input of a pure function).  Leaves of the result have a leading axis N.
        """
        self._check_action(actions, 1)
        # The pool is not the successors' (they never reset): left out, it is not copied N times.
        successors = jax.vmap(self.transition, in_axes=(None, 0))(state.without_pool(), actions)
        # Checked inside a vmap over the N successors: their worlds count with the batch's.
        return successors.replace(done=jax.vmap(lambda d: self.task.within_worlds(d, "branch"))(successors.done))
