"""Tasks as pure functions, wrapped by the paper's transforms (SPEC §1).

An environment here is a frozen object holding only static things (the task,
the backend, the time limit); everything that changes lives in an explicit
`EnvState` pytree, so `reset`, `step` and `branch` are pure, jittable and
vmappable.  One `step` applies, in order:

1. the action clip  `a <- clip(a, low, high)` to the task's action range before the task
   sees it (the reference clips to the action space; `clip_actions=False` opts out): every
   Brax task computes its control cost from the action it is given, so an unclipped action
   would pay for, and on a flipped task earn, noise with no physical effect.  The range is
   the one the task's controls correspond to (`brax_action_range`): MuJoCo's control range,
   or [-1, 1] for the humanoids, which rescale [-1, 1] onto theirs;
2. the task's own dynamics `(s, a) -> (s', r, natural_terminal)`;
3. the reward flip   `r' = r` if `t <= t0` else `-r`, with `t` the step at
   which the action was taken and `t0` carried in the state (traced: a vmapped
   grid over gamma has one `t0` per run);
4. the time limit    `terminal = natural_terminal or t + 1 >= time_limit`
   (a true terminal because time is in the observation);
5. the time feature  `obs = [task_obs, t / 1000]`;
6. auto-reset        after a terminal the next state is a *fresh* random
   reset: episode `e` of an env starts from `reset(fold_in(key, e))`, a key
   of its own (never a start state used twice), computed only for the envs
   whose episode ended, in packed rounds (`resets.masked_reset`), or with
   `start_pool=P` drawn ahead, P per env, all envs at once
   (`resets.refill_pools`).

`branch(state, actions)` applies 1-5 (no auto-reset) for N actions from the
same state `S_t`, leaving the main state untouched: PPO-TD-Ex's "reset the
simulator to S_t" is a `vmap` of the transition with the state broadcast.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from discount_jax import linesearch, mjx_warp, resets
from discount_jax.checks import check_int, is_int

TIME_FEATURE_SCALE = 1000.0
DEFAULT_TIME_LIMIT = 1000
FLIP_THRESHOLD = 0.05
# How an episode's start state is drawn (recorded by sweeps, which resume only under the same scheme).
START_SCHEME = "episode e from fold_in(key, e)"
# "No flip" is a t0 no episode step can exceed; an int32 so it can be traced.
NO_FLIP = int(jnp.iinfo(jnp.int32).max)

MUJOCO_TASKS = ("halfcheetah", "walker2d", "hopper", "ant", "humanoid", "humanoidstandup")
PROBE_TASKS = ("probe",)
TASKS = MUJOCO_TASKS + PROBE_TASKS
BACKENDS = ("mjx", "generalized", "positional", "spring")
MJX_IMPLS = ("jax", "warp")  # MJX's implementations; warp is opt-in (mjx_warp.py)


@struct.dataclass
class EnvState:
    """State of one wrapped environment.

    `obs`, `t` describe the current state `S_t` (after any auto-reset);
    `reward`, `raw_reward`, `done` describe the transition that led here.
    """

    sim: Any  # the task's own state (Brax `State` or the probe's state)
    obs: jax.Array  # [obs_size] task observation with the time feature last
    reward: jax.Array  # learning reward r' of the last transition
    raw_reward: jax.Array  # the task's reward r of the last transition
    done: jax.Array  # 1.0 if the last transition was terminal (m = 1 - done)
    t: jax.Array  # int32 step count of `obs` inside its episode (0 at reset)
    flip_t0: jax.Array  # int32 flip step t0 (NO_FLIP: no flip)
    key: jax.Array  # the env's reset key: episode e starts from `fold_in(key, e)`
    episode: jax.Array  # int32 index of the current episode (0 from `reset`)
    # With a start pool (`make_env(start_pool=P)`): the starts `(sim, obs, t)` of episodes
    # `pool_first .. pool_first + P - 1`, leading axis P (warp's shared fields left out); else None.
    pool: Any = None
    pool_first: Any = None  # int32 episode index of `pool[0]`


class Task(Protocol):
    """What a raw task provides: pure reset/step over its own state, and the range of actions it accepts."""

    observation_size: int
    action_size: int
    action_low: np.ndarray  # [action_size] lower end of the action range (brax_action_range)
    action_high: np.ndarray  # [action_size] upper end

    def reset(self, key: jax.Array) -> Any: ...

    def step(self, sim: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        """Returns `(sim', obs', reward, natural_terminal)`."""
        ...

    def observe(self, sim: Any) -> jax.Array: ...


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


def flipped_reward(raw_reward: jax.Array, t: jax.Array, flip_t0: jax.Array) -> jax.Array:
    """`r'(s, t) = r(s)` for `t <= t0`, `-r(s)` for `t > t0`."""
    return jnp.where(t > flip_t0, -raw_reward, raw_reward)


def with_time_feature(task_obs: jax.Array, t: jax.Array) -> jax.Array:
    """Appends `t / 1000` to the observation."""
    feature = (t / TIME_FEATURE_SCALE).astype(task_obs.dtype)
    return jnp.concatenate([task_obs, feature[None]])


# Brax's tasks that map an action in [-1, 1] linearly onto each actuator's control range (`step` rescales);
# the others pass the action to MuJoCo as its control.
RESCALED_TASKS = ("humanoid", "humanoidstandup")


def brax_action_range(name: str, sys: Any, action_size: int) -> tuple[np.ndarray, np.ndarray]:
    """The actions a Brax task accepts, `(low, high)` per dimension: what its controls' range corresponds to.

    The tasks that rescale (`RESCALED_TASKS`) take [-1, 1]; the others take the actuators' control range
    (MuJoCo's `ctrlrange`, [-1, 1] for halfcheetah, hopper, walker2d and ant).  Beyond it MuJoCo clamps the
    control, so an action outside changes the task's control cost but not its motion.
    """
    if name in RESCALED_TASKS:
        return np.full((action_size,), -1.0, np.float32), np.full((action_size,), 1.0, np.float32)
    ctrl_range = np.asarray(sys.actuator_ctrlrange, np.float32).reshape(action_size, 2)
    return ctrl_range[:, 0].copy(), ctrl_range[:, 1].copy()


class BraxTask:
    """A Brax environment seen as a `Task` (any Brax backend).

    MJX and Brax rely on implicit rank promotion internally, so their calls run
    with it allowed even where the caller (our tests) raises on it.
    """

    def __init__(self, name: str, backend: str, mjx_solver: tuple[int, int] | None = None,
                 mjx_linesearch_chunk: int = 0, mjx_impl: str = "jax", warp_worlds: int = 1,
                 **kwargs: Any):  # fmt: skip
        from brax import envs as brax_envs

        self.name = name
        self.linesearch_chunk = mjx_linesearch_chunk
        self.brax_env = brax_envs.get_environment(name, backend=backend, **kwargs)
        if mjx_solver is not None:
            # Opt-in, changes the physics (BENCHMARKS.md gives its fidelity): MuJoCo's solver and
            # line-search iteration caps, as Brax already sets them for ant and humanoid (1, 4).
            iterations, ls_iterations = mjx_solver
            self.brax_env.sys = self.brax_env.sys.tree_replace(
                {"opt.iterations": iterations, "opt.ls_iterations": ls_iterations}
            )
        # On warp, the worlds one program steps at once (its shared contact buffer is sized for them).
        self.worlds = warp_worlds if mjx_impl == "warp" else None
        if mjx_impl == "warp":
            mjx_warp.use_warp(self.brax_env, warp_worlds)
        # Brax's `observation_size` runs a reset eagerly; the shape alone is enough.
        shape = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape
        self.observation_size = int(shape[-1])
        self.action_size = int(self.brax_env.action_size)
        self.action_low, self.action_high = brax_action_range(name, self.brax_env.sys, self.action_size)

    def _linesearch(self):
        # Same values, fewer idle iterations under vmap (linesearch.py); takes effect while tracing.
        return linesearch.chunked_linesearch(self.linesearch_chunk)

    def reset(self, key: jax.Array) -> Any:
        with jax.numpy_rank_promotion("allow"), self._linesearch():
            return self.brax_env.reset(key)

    def step(self, sim: Any, action: jax.Array):
        with jax.numpy_rank_promotion("allow"), self._linesearch():
            nxt = self.brax_env.step(sim, action)
        # Brax reports done for natural terminations only (we apply no Brax wrappers).
        return nxt, nxt.obs, nxt.reward, nxt.done

    def observe(self, sim: Any) -> jax.Array:
        return sim.obs

    def per_world(self, tree: Any) -> Any:
        """`tree` without the fields all worlds share (warp's contact buffer; none on JAX)."""
        return tree if self.worlds is None else mjx_warp.per_world(tree)

    def with_shared(self, tree: Any, shared_from: Any) -> Any:
        """`per_world`'s inverse, the shared fields taken from `shared_from`."""
        return tree if self.worlds is None else mjx_warp.with_shared(tree, shared_from)


@struct.dataclass
class ProbeState:
    position: jax.Array  # int32 steps taken along the chain
    context: jax.Array  # [1] drawn U(-1, 1) at reset, constant in an episode


@dataclasses.dataclass(frozen=True)
class ProbeTask:
    """A tiny pure-JAX chain with closed-form values, for fast learning tests.

    The agent walks `length` steps along a chain whatever it does; the episode
    ends naturally after step `length` (never, if `length` is 0).  Each episode
    draws a context `c ~ U(-1, 1)`; the observation is `[position / length, c]`
    and the reward is

        r = 1 - action_weight * mean((clip(a, -1, 1) - c / 2)**2),

    so with `action_weight = 0` every reward is 1 and the H-step value of the
    state at position `p` is `v^H = min(H, length - p)`; with `action_weight > 0`
    a policy that reads the context does better (the best mean is `c / 2`).
    """

    length: int = 16
    action_weight: float = 1.0
    action_size: int = 1
    observation_size: int = 2

    @property
    def action_low(self) -> np.ndarray:
        return np.full((self.action_size,), -1.0, np.float32)

    @property
    def action_high(self) -> np.ndarray:
        return np.full((self.action_size,), 1.0, np.float32)

    def reset(self, key: jax.Array) -> ProbeState:
        context = jax.random.uniform(key, (1,), minval=-1.0, maxval=1.0)
        return ProbeState(position=jnp.zeros((), jnp.int32), context=context)

    def observe(self, sim: ProbeState) -> jax.Array:
        scale = float(max(self.length, 1))
        return jnp.concatenate([(sim.position / scale)[None], sim.context]).astype(jnp.float32)

    def step(self, sim: ProbeState, action: jax.Array):
        error = jnp.clip(action, -1.0, 1.0) - 0.5 * sim.context
        reward = 1.0 - self.action_weight * jnp.mean(jnp.square(error))
        nxt = sim.replace(position=sim.position + 1)
        natural = nxt.position >= self.length if self.length > 0 else jnp.zeros((), bool)
        return nxt, self.observe(nxt), reward.astype(jnp.float32), natural.astype(jnp.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """A task wrapped by the action clip, time feature, time limit, reward flip and auto-reset."""

    task_name: str
    task: Any
    backend: str
    time_limit: int = DEFAULT_TIME_LIMIT
    default_flip_t0: int = NO_FLIP
    start_pool: int = 0  # P > 0: each env holds its next P episode starts (`step`)
    clip_actions: bool = True  # [choice] the reference's clip to the action range; False: the raw action

    @property
    def observation_size(self) -> int:
        return self.task.observation_size + 1

    @property
    def action_size(self) -> int:
        return self.task.action_size

    def reset(self, key: jax.Array, flip_t0: jax.Array | int | None = None) -> EnvState:
        """A fresh start state `S_0` (episode 0 of `key`); `flip_t0` overrides the env's default (may be traced)."""
        t0 = jnp.asarray(self.default_flip_t0 if flip_t0 is None else flip_t0, jnp.int32)
        episode = jnp.zeros((), jnp.int32)
        sim, obs, t = self.start(key, episode)
        zero = jnp.zeros((), jnp.float32)
        pool = first = None
        if self.start_pool:
            pool, first = resets.next_starts(self._draw, self.start_pool, key, episode), episode + 1
        return EnvState(
            sim=sim, obs=obs, reward=zero, raw_reward=zero, done=zero, t=t, flip_t0=t0, key=key,
            episode=episode, pool=pool, pool_first=first,
        )  # fmt: skip

    def start(self, key: jax.Array, episode: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        """The start state `(sim, obs, t)` of episode `episode` of the env with reset key `key`."""
        sim = self.task.reset(jax.random.fold_in(key, episode))
        t = jnp.zeros((), jnp.int32)
        return sim, with_time_feature(self.task.observe(sim), t), t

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
        if not self.clip_actions:
            return action
        return jnp.clip(action, jnp.asarray(self.task.action_low), jnp.asarray(self.task.action_high))

    def transition(self, state: EnvState, action: jax.Array) -> EnvState:
        """One step from `S_t` without auto-reset: `(S_{t+1}, R'_{t+1}, R_{t+1}, terminal)`.

        The task steps with `clip(action)`; the caller keeps the action it sampled (the policy's
        log-probability is of the unclipped sample, as in the reference).
        """
        self._check_action(action, 0)
        sim, task_obs, raw_reward, natural = self.task.step(state.sim, self.clip(action))
        t_next = state.t + 1
        done = jnp.maximum(natural.astype(jnp.float32), (t_next >= self.time_limit).astype(jnp.float32))
        raw_reward = raw_reward.astype(jnp.float32)
        return state.replace(
            sim=sim,
            obs=with_time_feature(task_obs, t_next),
            reward=flipped_reward(raw_reward, state.t, state.flip_t0),
            raw_reward=raw_reward,
            done=done,
            t=t_next,
        )

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """`transition`, then, if it was terminal, the start of the next episode `e`: `start(key, e)`.

        Without a start pool the start is computed only where an episode ended, also in a
        vmapped batch (`resets.masked_reset`).  With one (`start_pool=P`) it is taken from the
        env's pool, and when any env of the batch has used its last, every env's pool is
        refilled with its next P starts (`resets.refill_pools`).  Either way its value is
        `start(key, e)` (to float rounding: a batch of another width may compile differently).
        """
        nxt = self.transition(state, action)
        done = self._check_worlds(nxt.done, "step")
        episode = state.episode + (done > 0.5).astype(jnp.int32)
        # On warp the contact buffer is shared by all worlds and rebuilt by each step: no reset touches it.
        per_world, with_shared = self._world_parts()
        current = (nxt.sim, nxt.obs, nxt.t)
        if not self.start_pool:
            fresh = resets.masked_reset(self._draw)(done, episode, state.key, per_world(current))
            sim, obs, t = with_shared(fresh, current)
            return nxt.replace(sim=sim, obs=obs, t=t, episode=episode)
        index = jnp.clip(episode - state.pool_first, 0, self.start_pool - 1)

        def take(pooled: jax.Array, now: Any) -> jax.Array:  # a plain select: no branch, no read-back
            ended = jnp.broadcast_to(done > 0.5, jnp.shape(now))
            return jax.lax.select(ended, pooled[index], jnp.asarray(now, pooled.dtype))

        sim, obs, t = with_shared(jax.tree.map(take, state.pool, per_world(current)), current)
        # Refill before the pool runs dry: the next episode's start must be in it at every step.
        need = (episode + 1 - state.pool_first >= self.start_pool).astype(jnp.float32)
        refill = resets.refill_pools(self._draw, self.start_pool)
        pool, first = refill(need, state.key, episode, state.pool, state.pool_first)
        return nxt.replace(sim=sim, obs=obs, t=t, episode=episode, pool=pool, pool_first=first)

    def _draw(self, episode: jax.Array, key: jax.Array) -> Any:
        """`start(key, episode)` without warp's shared fields: what a reset or a pool holds per env."""
        return self._world_parts()[0](self.start(key, episode))

    def map_per_world(self, fn: Any, tree: Any) -> Any:
        """`jax.tree.map(fn, tree)` for a tree holding env states, leaving warp's shared fields as they are."""
        per_world, with_shared = self._world_parts()
        return with_shared(jax.tree.map(fn, per_world(tree)), tree)

    def _world_parts(self) -> tuple[Any, Any]:
        """The task's `(per_world, with_shared)`; identities for a task whose worlds share nothing."""
        return tuple(getattr(self.task, name, _keep) for name in ("per_world", "with_shared"))

    def _check_worlds(self, done: jax.Array, what: str) -> jax.Array:
        """`done`, after refusing (while tracing) a batch of more worlds than warp's buffers were made for."""
        worlds = getattr(self.task, "worlds", None)
        if worlds is None:
            return done
        message = (f"{self.task_name} on warp: this program's {what} runs {{n}} worlds at once, but the env was "
                   f"built for warp_worlds={worlds} (runs x envs per run x TD-Ex successors); build it with more")  # fmt: skip
        return resets.batch_at_most(worlds, message)(done)

    def branch_origin(self, state_t: EnvState, state_tp1: EnvState, from_reference: jax.Array) -> EnvState:
        """The state PPO-TD-Ex's successors start from (any leading batch axes, a traced switch).

        The paper: `S_t`, the state the main action was taken in.  [choice] The reference
        (`from_reference`): the state after the main step, i.e. `S_{t+1}` or, when that step ended
        the episode, the next episode's start, with `t = 0` (its oracle's `set_state` restarts the
        time-limit counter): the time feature reads 0, the time limit is a full episode away and
        the flip (`t > t0`) is off.  Pools are dropped: successors never reset.
        """
        paper = state_t.replace(pool=None, pool_first=None)
        reference = state_tp1.replace(pool=None, pool_first=None)
        reference = reference.replace(t=jnp.zeros_like(reference.t), obs=reference.obs.at[..., -1].set(0.0))
        return jax.tree.map(lambda p, r: jnp.where(from_reference, r, p), paper, reference)

    def branch(self, state: EnvState, actions: jax.Array) -> EnvState:
        """N successors of `S_t` (same `t`), one per row of `actions` [N, action_size].

        Successors do not auto-reset; the main `state` is not changed (it is an
        input of a pure function).  Leaves of the result have a leading axis N.
        """
        self._check_action(actions, 1)
        # The pool is not the successors' (they never reset): left out, it is not copied N times.
        successors = jax.vmap(self.transition, in_axes=(None, 0))(state.replace(pool=None, pool_first=None), actions)
        # Checked inside a vmap over the N successors: their worlds count with the batch's.
        return successors.replace(done=jax.vmap(lambda d: self._check_worlds(d, "branch"))(successors.done))


def _keep(tree: Any, *unused: Any) -> Any:
    return tree


# Each env's pool of episode starts on the MuJoCo tasks, unless told otherwise: the same values, a faster
# env step for ant, humanoid and hopper on warp (BENCHMARKS.md, "A start pool"). The probe's reset is a few flops.
DEFAULT_START_POOL = 8


def check_clip_actions(clip_actions: Any) -> None:
    if not isinstance(clip_actions, (bool, np.bool_)):
        raise ValueError(f"clip_actions must be True (clip to the task's action range) or False, got {clip_actions!r}")


def check_start_pool(start_pool: Any) -> None:
    check_int("start_pool", start_pool, minimum=0, allowed="0: no pool")


def resolve_start_pool(task: str, start_pool: int | None) -> int:
    """`start_pool`, or for None the default: `DEFAULT_START_POOL` on the MuJoCo tasks, none on the probe."""
    if start_pool is not None:
        return start_pool
    return DEFAULT_START_POOL if task in MUJOCO_TASKS else 0


def check_mjx_solver(task: str, backend: str, mjx_solver: Any) -> None:
    """`mjx_solver` must be `(iterations, ls_iterations)`, integers >= 1, for a MuJoCo task on mjx."""
    if backend != "mjx" or task not in MUJOCO_TASKS:
        raise ValueError(f"mjx_solver applies to the MuJoCo tasks on the mjx backend, got {task!r} on {backend!r}")
    if (
        not isinstance(mjx_solver, (tuple, list))
        or len(mjx_solver) != 2
        or not all(is_int(v, 1) for v in mjx_solver)
    ):
        raise ValueError(f"mjx_solver must be (iterations, ls_iterations), integers >= 1, got {mjx_solver!r}")


def check_mjx_linesearch_chunk(task: str, backend: str, chunk: Any) -> None:
    """`chunk` must be an integer >= 1 (0: MJX's own loop), for a MuJoCo task on mjx."""
    if backend != "mjx" or task not in MUJOCO_TASKS:
        raise ValueError(
            f"mjx_linesearch_chunk applies to the MuJoCo tasks on the mjx backend, got {task!r} on {backend!r}"
        )
    linesearch.check_chunk(chunk)


def check_mjx_impl(task: str, backend: str, mjx_impl: Any, warp_worlds: Any = None, chunk: Any = None) -> None:
    """`mjx_impl` is one of MJX_IMPLS; "warp" needs a MuJoCo task on mjx, `warp_worlds` >= 1, no line-search chunk."""
    if mjx_impl not in MJX_IMPLS:
        raise ValueError(f"unknown mjx_impl {mjx_impl!r}; allowed: {', '.join(MJX_IMPLS)}")
    if mjx_impl == "jax":
        if warp_worlds is not None:
            raise ValueError(f"warp_worlds applies to mjx_impl='warp' only, got warp_worlds={warp_worlds!r}")
        return
    if backend != "mjx" or task not in MUJOCO_TASKS:
        raise ValueError(f"mjx_impl='warp' applies to the MuJoCo tasks on the mjx backend, got {task!r} on {backend!r}")
    if not is_int(warp_worlds, 1):
        raise ValueError(f"mjx_impl='warp' needs warp_worlds, the worlds stepped at once (an integer >= 1), got {warp_worlds!r}")
    if chunk:
        raise ValueError(f"mjx_linesearch_chunk={chunk!r} is MJX's JAX solver's; with mjx_impl='warp' leave it unset or 0")
    why = mjx_warp.unavailable()
    if why is not None:
        raise ValueError(f"mjx_impl='warp' needs MuJoCo Warp: {why}")


def check_mjx_options(tasks: Any, backend: str, mjx_solver: Any = None, mjx_linesearch_chunk: Any = None,
                      mjx_impl: str = "jax") -> None:  # fmt: skip
    """The MJX options, checked for every task a command will run, before anything compiles."""
    for task in tasks:
        if mjx_solver is not None:
            check_mjx_solver(task, backend, mjx_solver)
        if mjx_linesearch_chunk is not None and mjx_impl == "jax":
            check_mjx_linesearch_chunk(task, backend, mjx_linesearch_chunk)
        check_mjx_impl(task, backend, mjx_impl, 1 if mjx_impl == "warp" else None, mjx_linesearch_chunk)


def make_env(
    task: str,
    *,
    backend: str = "mjx",
    flip_t0: int | None = None,
    time_limit: int = DEFAULT_TIME_LIMIT,
    mjx_solver: tuple[int, int] | None = None,
    mjx_linesearch_chunk: int | None = None,
    mjx_impl: str = "jax",
    warp_worlds: int | None = None,
    start_pool: int | None = None,
    clip_actions: bool = True,
    **task_kwargs: Any,
) -> Env:
    """The wrapped environment for `task` (SPEC §1).

    `task` is one of the six MuJoCo tasks (Brax's environments, any Brax
    backend by name) or `"probe"` (a pure-JAX chain, see `ProbeTask`; its
    options go in `task_kwargs`).  `flip_t0` is the default flip step (None:
    no flip; `flip_step(gamma)` gives the paper's); `reset` can override it
    with a traced per-run value.  `mjx_solver=(iterations, ls_iterations)`
    caps MuJoCo's solver (opt-in: it changes the physics; BENCHMARKS.md gives
    its speed and fidelity).  `mjx_linesearch_chunk=K` runs MJX's line
    search in unrolled chunks of K that stop once every env in the batch is
    done: the same values (tested bit for bit), fewer idle iterations under
    vmap.  None (the default) is `linesearch.DEFAULT_CHUNK` on the MuJoCo
    tasks on mjx (BENCHMARKS.md, "MJX's line search in chunks"); 0 is MJX's
    own 50-step loop.  `mjx_impl="warp"` runs the
    task on MuJoCo Warp (opt-in, needs `warp-lang`; `mjx_warp.py`), sized
    for `warp_worlds` worlds stepped at once (runs x envs per run x TD-Ex
    successors; a program that steps more is refused while tracing).  The
    chunked line search is MJX's JAX solver's, so warp takes none.
    `start_pool=P` keeps each env's next P episode starts in its state and
    refills every env's pool at once when one runs dry, instead of resetting
    in packed rounds on every step where an episode ended: the same values,
    P more starts held per env (`Env.step`).  None (the default) is
    `DEFAULT_START_POOL` (8) on the MuJoCo tasks and 0 (no pool) on the probe.
    `clip_actions=True` (the default, the reference's choice) clips each action to the
    task's action range before the task's step; False passes the raw sample.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    check_int("time_limit", time_limit, minimum=1)
    t0 = resolve_flip_t0(flip_t0)
    check_clip_actions(clip_actions)
    if start_pool is not None:
        check_start_pool(start_pool)
    if mjx_solver is not None:
        check_mjx_solver(task, backend, mjx_solver)
        task_kwargs["mjx_solver"] = tuple(mjx_solver)
    if mjx_linesearch_chunk is not None:
        check_mjx_linesearch_chunk(task, backend, mjx_linesearch_chunk)
    check_mjx_impl(task, backend, mjx_impl, warp_worlds, mjx_linesearch_chunk)
    if mjx_impl == "warp":
        task_kwargs.update(mjx_impl="warp", warp_worlds=warp_worlds, mjx_linesearch_chunk=0)
    elif task in MUJOCO_TASKS and backend == "mjx":
        task_kwargs["mjx_linesearch_chunk"] = linesearch.resolve_chunk(mjx_linesearch_chunk)
    if task == "probe":
        raw = ProbeTask(**task_kwargs)
    else:
        raw = BraxTask(task, backend, **task_kwargs)
    return Env(task_name=task, task=raw, backend=backend, time_limit=time_limit, default_flip_t0=t0,
               start_pool=resolve_start_pool(task, start_pool), clip_actions=clip_actions)  # fmt: skip
