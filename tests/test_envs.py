"""SPEC §1: the tasks and the transforms (time feature, limit, flip, auto-reset, branch)."""

import dataclasses
import re
import types

import jax
import jax.numpy as jnp
from jax import lax
import numpy as np
import pytest

import bench
import discount_jax as dj
from discount_jax import envs, experiment
from discount_jax.envs import linesearch

# Warp against JAX over the 12 halfcheetah steps below (CPU, 2026-12-14, max abs difference measured): qpos 1.9e-6,
# rewards 5.7e-6, observations 1.7e-4 (velocities up to 16).
TOL_WARP = {"qpos": 2e-5, "reward": 5e-5, "obs": 2e-3}


@pytest.mark.parametrize(
    "gamma, t0", [(0.9, 29), (0.93, 42), (0.95, 59), (0.97, 99), (0.99, 299), (0.995, 598)]
)
def test_flip_step_matches_the_definition(gamma, t0):
    assert dj.flip_step(gamma) == t0
    # min{t : gamma^t < 0.05}, checked against the definition directly.
    assert gamma**t0 < 0.05 <= gamma ** (t0 - 1)


@pytest.mark.parametrize("gamma", [0.0, 1.0, -0.5, 1.5, float("nan"), "0.9", True])
def test_flip_step_rejects_gamma_outside_open_unit_interval(gamma):
    with pytest.raises(ValueError, match="gamma"):
        dj.flip_step(gamma)


def test_bad_task_backend_and_t0_raise_before_compiling():
    with pytest.raises(ValueError, match="unknown task 'cheetah'.*halfcheetah"):
        dj.make_env("cheetah")
    with pytest.raises(ValueError, match="unknown backend 'warp'.*mjx"):
        dj.make_env("halfcheetah", backend="warp")
    with pytest.raises(ValueError, match="flip_t0 .*-1"):
        dj.make_env("probe", flip_t0=-1)
    with pytest.raises(ValueError, match="time_limit"):
        dj.make_env("probe", time_limit=0)


def test_mjx_solver_option_caps_the_solver_and_rejects_bad_values():
    assert dj.make_env("hopper").task.brax_env.sys.opt.ls_iterations == 50  # its XML: 4 iterations, 50 line search
    sys = dj.make_env("hopper", mjx_solver=(4, 2)).task.brax_env.sys
    assert (int(sys.opt.iterations), int(sys.opt.ls_iterations)) == (4, 2)
    for bad in [(0, 4), (4,), (4, 4.0), "4,4"]:
        with pytest.raises(ValueError, match="mjx_solver must be"):
            dj.make_env("hopper", mjx_solver=bad)
    with pytest.raises(ValueError, match="mjx backend"):
        dj.make_env("probe", mjx_solver=(4, 4))
    with pytest.raises(ValueError, match="mjx_solver must be"):
        dj.StaticConfig(task="hopper", total_steps=2048, env=dj.EnvConfig(mjx_solver=(0, 1)))


def test_wrong_action_shapes_raise():
    env = dj.make_env("probe")
    state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"shape \[action_size\].*got \(2,\)"):
        env.step(state, jnp.zeros(2))
    with pytest.raises(ValueError, match=r"shape \[N, action_size\].*got \(1,\)"):
        env.branch(state, jnp.zeros(1))
    with pytest.raises(ValueError, match=r"shape \[N, action_size\].*got \(3, 2\)"):
        env.branch(state, jnp.zeros((3, 2)))


def _scan_probe(env, key, n, flip_t0=None, actions=None):
    state = env.reset(key, None if flip_t0 is None else envs.EnvParams(flip_t0=flip_t0))
    actions = jnp.zeros((n, env.action_size)) if actions is None else actions

    def step(s, a):
        nxt = env.step(s, a)
        return nxt, (s.t, s.obs, nxt)

    return jax.lax.scan(step, state, actions)


def test_time_feature_counts_steps_and_restarts_after_a_terminal():
    env = dj.make_env("probe", length=7)
    _, (t, obs, nxt) = jax.jit(lambda k: _scan_probe(env, k, 20))(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(t, np.arange(20) % 7)
    np.testing.assert_allclose(obs[:, -1], (np.arange(20) % 7) / 1000.0)
    np.testing.assert_array_equal(nxt.done, (np.arange(20) % 7 == 6).astype(np.float32))
    assert obs.shape[-1] == env.observation_size == 3


def test_time_limit_is_a_terminal_exactly_at_step_1000():
    env = dj.make_env("probe", length=0)  # no natural termination
    _, (t, _, nxt) = jax.jit(lambda k: _scan_probe(env, k, 2500))(jax.random.PRNGKey(2))
    done_at = np.flatnonzero(np.asarray(nxt.done))
    np.testing.assert_array_equal(done_at, [999, 1999])  # the 1000th and 2000th transitions
    assert int(t[999]) == 999 and int(t[1000]) == 0
    assert int(np.max(t)) == 999


def test_flipped_reward_is_minus_raw_reward_after_t0():
    env = dj.make_env("probe", length=0)
    actions = jax.random.normal(jax.random.PRNGKey(3), (40, 1))
    _, (t, _, nxt) = jax.jit(lambda k: _scan_probe(env, k, 40, flip_t0=12, actions=actions))(jax.random.PRNGKey(4))
    t, reward, raw = np.asarray(t), np.asarray(nxt.reward), np.asarray(nxt.raw_reward)
    assert np.all(raw != 0)
    np.testing.assert_array_equal(reward[t <= 12], raw[t <= 12])
    np.testing.assert_array_equal(reward[t > 12], -raw[t > 12])
    # No flip by default: r' = r everywhere.
    _, (_, _, plain) = jax.jit(lambda k: _scan_probe(dj.make_env("probe", length=0), k, 40))(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(plain.reward, plain.raw_reward)


def test_flip_t0_can_be_traced_per_run_under_vmap():
    env = dj.make_env("probe", length=0)
    t0s = jnp.array([3, 10, envs.NO_FLIP], jnp.int32)
    run = jax.jit(jax.vmap(lambda k, t0: _scan_probe(env, k, 20, flip_t0=t0)[1]))
    t, _, nxt = run(jax.random.split(jax.random.PRNGKey(5), 3), t0s)
    flipped = np.asarray(nxt.reward) == -np.asarray(nxt.raw_reward)
    np.testing.assert_array_equal(flipped, np.asarray(t) > np.asarray(t0s)[:, None])


def test_an_env_is_its_config_its_transforms_in_order_and_its_run_parameters():
    # The config resolved for the task; the transforms in SPEC order (no clip without clip_actions); the time
    # feature at the index it is appended at; the env parameters taken from a run's hyper-parameters by name.
    env = dj.make_env("probe", length=4, time_limit=9, flip_t0=5)
    assert env.config == dj.EnvConfig(time_limit=9, start_pool=0, mjx_linesearch_chunk=None,
                                      task_kwargs=(("length", 4),))  # fmt: skip
    kinds = [type(tr) for tr in env.transforms]
    assert kinds == [envs.transforms.ActionClip, envs.transforms.RewardFlip, envs.transforms.TimeLimit,
                     envs.transforms.TimeFeature]  # fmt: skip
    assert env.transforms[2].limit == 9 and env.transforms[3].index == 2 == env.task.observation_size
    assert [type(tr) for tr in dj.make_env("probe", clip_actions=False).transforms][0] is envs.transforms.RewardFlip
    assert int(env.reset(jax.random.PRNGKey(0)).params.flip_t0) == 5  # the env's default parameters
    hp = dj.stack_hparams([dj.hparams("ppo", flip_t0=3), dj.hparams("ppo")])
    np.testing.assert_array_equal(envs.EnvParams.of(hp).flip_t0, [3, envs.NO_FLIP])
    with pytest.raises(ValueError, match="resolved"):
        envs.Env(task_name="probe", task=env.task, config=dj.EnvConfig())


def test_the_reference_branch_restarts_the_time_feature_at_its_own_index():
    # A transform that appends after the time feature: TD-Ex's reference origin (t = 0) rewrites the time
    # feature where it is, not the observation's last entry, which stays the other transform's.
    @dataclasses.dataclass(frozen=True, eq=False)
    class AppendSeven(envs.Transform):
        def observation_size(self, size):
            return size + 1

        def observe(self, obs, t):
            return jnp.concatenate([obs, jnp.full((1,), 7.0, obs.dtype)])

    env = dj.make_env("probe", length=8)
    object.__setattr__(env, "transforms", (*env.transforms, AppendSeven()))
    state = env.reset(jax.random.PRNGKey(9))
    for _ in range(3):
        state = env.step(state, jnp.zeros(1))
    nxt = env.step(state, jnp.zeros(1))
    assert env.observation_size == 4 and nxt.obs.shape == (4,)
    np.testing.assert_allclose(nxt.obs[2:], [4 / 1000, 7.0])
    origin = env.branch_origin(state, nxt, jnp.asarray(True))
    assert int(origin.t) == 0 and origin.pool is None
    np.testing.assert_array_equal(origin.obs, nxt.obs.at[2].set(0.0))  # only the time feature changed
    np.testing.assert_array_equal(env.branch_origin(state, nxt, jnp.asarray(False)).obs, state.obs)


def test_auto_reset_is_fresh_across_episodes_and_keys():
    env = dj.make_env("probe", length=3)
    run = jax.jit(jax.vmap(lambda k: _scan_probe(env, k, 30)[1]))
    t, obs, _ = run(jax.random.split(jax.random.PRNGKey(6), 2))
    starts = np.asarray(obs[:, np.asarray(t[0]) == 0, 1])  # the context of each episode start
    assert starts.shape == (2, 10)
    assert len(np.unique(starts[0])) == 10  # a new random start every episode
    assert not np.any(np.isin(starts[0], starts[1]))  # and different across keys


def test_branch_with_the_taken_action_reproduces_step_and_leaves_state_alone():
    env = dj.make_env("probe", length=5, flip_t0=2)
    state = env.reset(jax.random.PRNGKey(7))
    for _ in range(3):
        state = env.step(state, jnp.array([0.3]))
    before = jax.tree.map(np.asarray, state)
    actions = jnp.array([[0.1], [-0.4], [0.9]])
    successors = jax.jit(env.branch)(state, actions)
    jax.tree.map(np.testing.assert_array_equal, jax.tree.map(np.asarray, state), before)
    assert successors.obs.shape == (3, env.observation_size)
    np.testing.assert_array_equal(successors.t, [4, 4, 4])
    stepped = jax.jit(env.step)(state, actions[1])
    np.testing.assert_array_equal(successors.obs[1], stepped.obs)
    np.testing.assert_array_equal(successors.reward[1], stepped.reward)
    np.testing.assert_array_equal(successors.raw_reward[1], stepped.raw_reward)
    assert float(stepped.reward) == -float(stepped.raw_reward)  # t = 3 > t0 = 2
    assert len(np.unique(np.asarray(successors.raw_reward))) == 3


def test_branch_successors_do_not_auto_reset():
    env = dj.make_env("probe", length=2)
    state = env.step(env.reset(jax.random.PRNGKey(8)), jnp.zeros(1))  # t = 1, next step terminal
    successors = env.branch(state, jnp.zeros((2, 1)))
    np.testing.assert_array_equal(successors.done, [1.0, 1.0])
    np.testing.assert_array_equal(successors.t, [2, 2])  # the terminal state, not a reset
    stepped = env.step(state, jnp.zeros(1))
    assert int(stepped.t) == 0 and float(stepped.done) == 1.0


def cheetah_program(env):
    """12 steps from `reset(key)`, branching into 2 successors at each: per step `(t, qpos, successors, next)`."""

    def rollout(key):
        state = env.reset(key)
        actions = jax.random.uniform(jax.random.PRNGKey(0), (12, env.action_size), minval=-1, maxval=1)

        def step(s, a):
            branched = env.branch(s, jnp.stack([a, -a]))
            nxt = env.step(s, a)
            return nxt, (s.t, s.sim.pipeline_state.qpos, branched, nxt)

        return jax.lax.scan(step, state, actions)[1]

    return rollout


CHEETAH_KEYS = jax.random.split(jax.random.PRNGKey(9), 2)


@pytest.fixture(scope="module")
def cheetah_rollout():
    """One compiled MJX program for every halfcheetah check: 12 steps, episodes of 5, branching at each.

    Without a start pool (the default on MuJoCo tasks is 8): the resets here come in packed rounds, the path the
    warp fixture's pool is compared against. With MJX's own line-search loop, which compiles in about two thirds
    of the time of the default's unrolled chunks and gives the same physics (tested below)."""
    env = dj.make_env("halfcheetah", time_limit=5, flip_t0=2, start_pool=0, mjx_linesearch_chunk=0)
    return env, jax.device_get(jax.jit(jax.vmap(cheetah_program(env)))(CHEETAH_KEYS))


@pytest.mark.mujoco
def test_mujoco_task_steps_under_jit_and_vmap(cheetah_rollout):
    env, (t, qpos, branched, nxt) = cheetah_rollout
    assert env.observation_size == 18 and env.action_size == 6
    np.testing.assert_array_equal(t[0], np.arange(12) % 5)
    np.testing.assert_array_equal(nxt.done[0], (np.arange(12) % 5 == 4).astype(np.float32))
    assert np.all(np.isfinite(nxt.obs))
    # Reward flip on a real task: t0 = 2.
    flipped = t[0] > 2
    np.testing.assert_array_equal(nxt.reward[0][flipped], -nxt.raw_reward[0][flipped])
    np.testing.assert_array_equal(nxt.reward[0][~flipped], nxt.raw_reward[0][~flipped])


@pytest.mark.mujoco
def test_mujoco_auto_reset_draws_fresh_start_states(cheetah_rollout):
    _, (t, qpos, _, _) = cheetah_rollout
    starts = qpos[:, t[0] == 0]  # [keys, episodes, nq]
    assert starts.shape[1] == 3
    assert not np.allclose(starts[0, 0], starts[0, 1]) and not np.allclose(starts[0, 1], starts[0, 2])
    assert not np.allclose(starts[0], starts[1])


@pytest.mark.mujoco
def test_mujoco_branch_reproduces_step(cheetah_rollout):
    # The same computation compiled batched (branch) and unbatched (step): XLA may
    # fuse it differently, so equality is to float32 rounding (seen: 1 ulp), not bitwise.
    _, (t, _, branched, nxt) = cheetah_rollout
    live = nxt.done[0] == 0
    np.testing.assert_allclose(branched.obs[0, live, 0], nxt.obs[0, live], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(branched.reward[0, :, 0], nxt.reward[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(branched.done[0, :, 0], nxt.done[0])
    np.testing.assert_array_equal(branched.t[0, :, 0], t[0] + 1)
    assert not np.allclose(branched.obs[0, :, 1], branched.obs[0, :, 0])  # the other action differs


def test_chunked_line_search_loop_equals_mjx_loop_for_every_trip_count():
    # A toy search whose trip count differs per batch element (0 to over the cap): the chunked
    # loop must give MJX's `_while_loop_scan` result exactly, for chunks that do and do not divide the cap,
    # or hold all of it.
    from mujoco.mjx._src import solver

    targets = jnp.array([0, 1, 3, 7, 8, 20], jnp.int32)

    def search(loop, target):
        cond = lambda v: v[0] < target  # noqa: E731
        body = lambda v: (v[0] + 1, v[1] * 0.5 + 1.0)  # noqa: E731
        return loop(cond, body, (jnp.zeros((), jnp.int32), jnp.ones(())), 8)

    expected = jax.jit(jax.vmap(lambda t: search(solver._while_loop_scan, t)))(targets)
    np.testing.assert_array_equal(expected[0], [0, 1, 3, 7, 8, 8])  # capped at 8 iterations
    for chunk in (1, 3, 8, 50):
        loop = lambda c, b, v, n: linesearch.chunked_while_loop_scan(c, b, v, n, chunk)  # noqa: E731
        got = jax.jit(jax.vmap(lambda t: search(loop, t)))(targets)
        for g, e in zip(got, expected):
            np.testing.assert_array_equal(g, e)


def test_chunked_line_search_keeps_mjx_loop_where_the_cap_fits_in_one_chunk():
    # Ant's and humanoid's cap of 4 with chunks of 8: MJX's loop (no `while`, nothing to skip at a large
    # batch); a cap above the chunk gets the `while` over chunks.
    from mujoco.mjx._src import solver

    def has_while(cap: int, chunk: int) -> bool:
        def search(target):
            return solver._while_loop_scan(lambda v: v < target, lambda v: v + 1, jnp.zeros((), jnp.int32), cap)

        with linesearch.chunked_linesearch(chunk):
            return "while[" in str(jax.make_jaxpr(jax.vmap(search))(jnp.arange(3)))

    assert not has_while(4, 8) and not has_while(8, 8) and not has_while(4, 0)
    assert has_while(9, 8) and has_while(50, 8)


# MJX's own line-search loop against the default's chunks, as one program compiled on different hosts moves: the
# largest difference of one halfcheetah program (2 envs, the test below) from itself compiled otherwise, over its
# first two transitions (CPU, 2026-12-19; |obs| up to 12): 1.9e-6 at XLA's default optimisation level against the
# suite's level 0; 4.8e-7 under the elemental emitter against the fusion emitters; 0 under --xla_cpu_max_isa=AVX or
# SSE4_2 (from the third transition 1.4e-6 to 5.8e-6, then growing tenfold every few steps: after 12, 1e-3 to 3e-3).
# The two loops in one program differ by 4.8e-7 under the elemental emitter and by 0 otherwise here; on an AVX-512
# host by 6.7e-4 after 12 steps. Ten times the largest over two transitions:
TOL_LINESEARCH_OBS = 2e-5


@pytest.mark.mujoco
@pytest.mark.parametrize("task", ["halfcheetah"])
def test_chunked_line_search_gives_the_same_trajectories(task):
    # The same physics: 2 envs x 2 transitions, MJX's own loop against the default: halfcheetah's cap of 50 in
    # unrolled chunks of 8. The loops run the same sequence of iterations (pinned exactly, on any host, by the toy
    # search above), but XLA fuses the code around a `while` of unrolled chunks otherwise than around MJX's `scan`,
    # so the two round differently on some hosts and MuJoCo's chaos amplifies it: compared to the rounding envelope
    # measured above (`TOL_LINESEARCH_OBS`), over two transitions. Ant's cap of 4 keeps MJX's own loop, the same
    # program (pinned on its jaxpr by the test above).
    chunked = dj.make_env(task)
    # The same Brax env with MJX's own loop (what `mjx_linesearch_chunk=0` builds), without building it again.
    plain = dataclasses.replace(chunked, task=envs.BraxTask(task, chunked.task.brax_env, linesearch_chunk=0))
    assert (plain.task.linesearch_chunk, chunked.task.linesearch_chunk) == (0, linesearch.DEFAULT_CHUNK)
    assert dj.make_env(task, mjx_linesearch_chunk=0).task.linesearch_chunk == 0
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2, 2, plain.action_size), minval=-1.0, maxval=1.0)

    def rollout(env):  # the observations after each transition (the reset's forward runs in `reset`; no auto-reset)
        state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
        return lax.scan(lambda s, a: (lambda n: (n, n.obs))(jax.vmap(env.transition)(s, a)), state, actions)[1]

    got_plain, got_chunked = jax.jit(lambda: (rollout(plain), rollout(chunked)))()  # one program, both loops
    assert np.abs(np.asarray(got_plain)).max() > 5.0  # the steps moved the cheetah: a comparison of substance
    np.testing.assert_allclose(got_chunked, got_plain, rtol=0, atol=TOL_LINESEARCH_OBS)


def test_a_program_traces_brax_reset_and_step_once_whatever_their_call_sites():
    # Brax's `fast` env (its unit-test env) counts the traces of its reset and step. A program that resets,
    # branches, steps and resets where episodes end (time limit 2) calls each from several places; each is
    # traced once (at most once for the reset, which `BraxTask` already traced for its observation size).
    from brax.envs import fast as brax_fast

    class Fast(brax_fast.Fast):  # its reward and done at reset as those of its step: float32, not weak-typed
        def reset(self, rng):
            return super().reset(rng).replace(reward=jnp.zeros(()), done=jnp.zeros(()))

    fast = Fast()
    fast.sys = types.SimpleNamespace(actuator_ctrlrange=np.array([[-1.0, 1.0]]))  # what `brax_action_range` reads
    env = envs.Env(task_name="fast", task=envs.BraxTask("fast", fast), config=dj.EnvConfig(time_limit=2, start_pool=0))
    before = fast.reset_count, fast.step_count

    def program(key):
        state = env.reset(key)
        actions = jnp.ones((3, env.action_size))
        branch_and_step = lambda s, a: (env.step(s, a), env.branch(s, jnp.stack([a, -a])))
        return lax.scan(branch_and_step, state, actions)

    jax.make_jaxpr(jax.vmap(program))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert fast.reset_count - before[0] <= 1 and fast.step_count - before[1] == 1
    task = envs.BraxTask("fast", fast)
    task._reset, task._step = task._brax_reset, task._brax_step  # Brax's functions called directly: traced per call
    env = dataclasses.replace(env, task=task)
    before = fast.reset_count, fast.step_count
    jax.make_jaxpr(jax.vmap(program))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert fast.reset_count - before[0] > 1 and fast.step_count - before[1] == 2


def test_chunked_line_search_option_rejects_bad_values():
    with pytest.raises(ValueError, match="mjx_linesearch_chunk must be"):
        dj.make_env("hopper", mjx_linesearch_chunk=-1)
    with pytest.raises(ValueError, match="MuJoCo tasks on the mjx backend"):
        dj.make_env("probe", mjx_linesearch_chunk=8)
    with pytest.raises(ValueError, match="mjx_linesearch_chunk must be"):
        dj.StaticConfig(task="hopper", total_steps=2048, env=dj.EnvConfig(mjx_linesearch_chunk=True))


def test_default_line_search_falls_back_to_mjx_loop_where_mjx_has_no_while_loop_scan(monkeypatch):
    # Another mujoco-mjx without `_while_loop_scan`: the default quietly keeps MJX's loop; asking for
    # chunks explicitly is an error that says why (raised where the swap would happen, at tracing).
    from mujoco.mjx._src import solver

    monkeypatch.delattr(solver, "_while_loop_scan")
    assert not linesearch.available() and linesearch.resolve_chunk(None) == 0
    assert linesearch.resolve_chunk(8) == 8
    with pytest.raises(RuntimeError, match="_while_loop_scan"):
        with linesearch.chunked_linesearch(8):
            pass


def test_reset_is_episode_zero():
    env = dj.make_env("probe", length=4)
    key = jax.random.PRNGKey(3)
    state = jax.jit(env.reset)(key)
    for got, want in ((state.sim, env.start(key, 0)[0]), (state.obs, env.start(key, 0)[1])):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(a, b)
    assert int(state.episode) == 0
    assert not np.array_equal(env.start(key, 0)[1], env.start(key, 1)[1])  # two episodes, two draws


@pytest.fixture(scope="module")
def cheetah_rollout_on_warp():
    """The `cheetah_rollout` program on MuJoCo Warp: 2 envs, each step branching into 2 (4 worlds at once), with a
    start pool of 2 (refilled at step 10, the envs' second end; `cheetah_rollout` resets in packed rounds)."""
    env = dj.make_env("halfcheetah", time_limit=5, flip_t0=2, mjx_impl="warp", warp_worlds=4, start_pool=2)
    rollout = cheetah_program(env)
    return env, rollout, jax.device_get(jax.jit(jax.vmap(rollout))(CHEETAH_KEYS))


@pytest.mark.mujoco
def test_warp_env_is_the_jax_env_with_resets_and_branches(cheetah_rollout, cheetah_rollout_on_warp):
    # The same MuJoCo physics in another float32 implementation (BENCHMARKS.md "MuJoCo Warp"): over 12 steps in
    # episodes of 5 (two auto-resets, from packed rounds on JAX and from the start pool on warp, warp's shared
    # contact buffer left alone) and 2 branches per step, warp gives JAX's values to float32 rounding.
    _, (t, qpos, branched, nxt) = cheetah_rollout
    _, _, (t_w, qpos_w, branched_w, nxt_w) = cheetah_rollout_on_warp
    np.testing.assert_array_equal(t_w, t)
    np.testing.assert_array_equal(nxt_w.done, nxt.done)
    np.testing.assert_array_equal(nxt_w.episode, nxt.episode)
    np.testing.assert_allclose(qpos_w, qpos, rtol=0, atol=TOL_WARP["qpos"])
    np.testing.assert_allclose(nxt_w.obs, nxt.obs, rtol=0, atol=TOL_WARP["obs"])
    np.testing.assert_allclose(nxt_w.reward, nxt.reward, rtol=0, atol=TOL_WARP["reward"])
    np.testing.assert_allclose(branched_w.obs, branched.obs, rtol=0, atol=TOL_WARP["obs"])
    np.testing.assert_allclose(branched_w.raw_reward, branched.raw_reward, rtol=0, atol=TOL_WARP["reward"])


@pytest.mark.parametrize("value", [-1, 1.5, True, "8"])
def test_a_bad_start_pool_is_refused_with_the_value(value):
    match = f"start_pool must be an integer >= 0 \\(0: no pool\\), got {value!r}"
    with pytest.raises(ValueError, match=match):
        dj.make_env("probe", start_pool=value)
    with pytest.raises(ValueError, match=match):
        dj.StaticConfig(task="probe", total_steps=2048, env=dj.EnvConfig(start_pool=value))
    with pytest.raises(ValueError, match=match):
        experiment.with_options(experiment.get_scale("tiny"), start_pool=value)


def test_the_start_pool_defaults_to_eight_on_the_mujoco_tasks_and_none_on_the_probe():
    assert dj.make_env("hopper").start_pool == envs.DEFAULT_START_POOL == 8
    assert dj.make_env("hopper", start_pool=0).start_pool == 0 and dj.make_env("probe").start_pool == 0
    assert dj.StaticConfig(task="hopper", total_steps=2048).make_env().start_pool == 8
    assert dj.StaticConfig(task="hopper", total_steps=2048, env=dj.EnvConfig(start_pool=3)).make_env().start_pool == 3
    scale = experiment.with_options(experiment.get_scale("tiny"), start_pool=0)
    assert experiment.with_options(scale).env.start_pool == 0 and experiment.get_scale("tiny").env.start_pool is None


@pytest.mark.mujoco
def test_warp_refuses_more_worlds_than_its_buffers_hold_before_compiling(cheetah_rollout_on_warp):
    env, rollout, _ = cheetah_rollout_on_warp  # built for 4 worlds: 2 envs x 2 branches
    three = jax.random.split(jax.random.PRNGKey(1), 3)
    with pytest.raises(ValueError, match="branch runs 6 worlds at once, but the env was built for warp_worlds=4"):
        jax.jit(jax.vmap(rollout)).lower(three)
    state = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(1), 6))  # shapes suffice
    with pytest.raises(ValueError, match="step runs 6 worlds at once"):
        jax.jit(jax.vmap(env.step)).lower(state, jnp.zeros((6, env.action_size)))


@pytest.mark.parametrize("kwargs, match", [
    (dict(task="halfcheetah", mjx_impl="wrap"), "unknown mjx_impl 'wrap'; allowed: jax, warp"),
    (dict(task="probe", mjx_impl="warp", warp_worlds=1), "MuJoCo tasks on the mjx backend, got 'probe'"),
    (dict(task="halfcheetah", mjx_impl="warp"), "needs warp_worlds"),
    (dict(task="halfcheetah", mjx_impl="warp", warp_worlds=0), "needs warp_worlds"),
    (dict(task="halfcheetah", mjx_impl="warp", warp_worlds=2, mjx_linesearch_chunk=8), "leave it unset or 0"),
    (dict(task="halfcheetah", warp_worlds=2), "warp_worlds applies to mjx_impl='warp' only"),
])  # fmt: skip
def test_bad_mjx_impl_options_are_refused_with_the_value(kwargs, match):
    task = kwargs.pop("task")
    with pytest.raises(ValueError, match=re.escape(match)):
        dj.make_env(task, **kwargs)


@pytest.mark.mujoco
def test_trainer_on_warp_is_sized_for_its_seeds_and_td_ex_branches():
    # 2 seeds x 1 env x 2 successors = 4 worlds: `run` sizes warp's buffers from the seeds, StaticConfig from
    # warp_runs; one run fewer is refused while tracing.
    kw = dict(algorithm="ppo_td_ex", n_extra=2, rollout_length=8, num_minibatches=2, epochs=1, mjx_impl="warp")
    frame = dj.run("halfcheetah", seeds=2, total_steps=16, time_limit=5, **kw)
    assert frame.attrs["static"]["warp_runs"] == 2 and len(frame) == 4
    assert np.all(np.isfinite(frame.actor_loss)) and np.all(frame.episode_length == 5)
    with pytest.raises(ValueError, match="runs 4 worlds at once, but the env was built for warp_worlds=2"):
        dj.run("halfcheetah", seeds=2, total_steps=16, time_limit=5, warp_runs=1, **kw)


@pytest.mark.mujoco
def test_td_ex_origins_chosen_per_run_on_warp_leave_the_shared_contact_buffer_alone(cheetah_rollout_on_warp):
    # A sweep's runs each choose TD-Ex's branch origin (a traced switch, batched over runs): the per-world fields
    # follow each run's switch, and the buffer all worlds share keeps no run axis, so the origins still branch.
    env = cheetah_rollout_on_warp[0]

    def origin_and_successors(key, from_reference):
        state = env.reset(key)
        nxt = env.step(state, jnp.full(env.action_size, 0.3))
        origin = env.branch_origin(state, nxt, from_reference)
        successors = env.branch(origin, jnp.stack([jnp.full(env.action_size, 0.5), jnp.zeros(env.action_size)]))
        return state.obs, nxt.obs, origin, successors.obs

    obs, nxt_obs, origin, successors = jax.jit(jax.vmap(origin_and_successors))(CHEETAH_KEYS, jnp.array([True, False]))
    dist = origin.sim.pipeline_state._impl.contact__dist
    assert dist.ndim == 1 and successors.shape == (2, 2, env.observation_size)
    np.testing.assert_array_equal(origin.t, [0, 0])
    np.testing.assert_array_equal(origin.obs[0, :-1], nxt_obs[0, :-1])  # the reference's: S_{t+1} at t = 0
    np.testing.assert_array_equal(origin.obs[0, -1], 0.0)
    np.testing.assert_array_equal(origin.obs[1], obs[1])  # the paper's: S_t
    assert np.all(np.isfinite(successors))


@pytest.mark.mujoco
def test_slicing_a_batch_of_warp_states_keeps_the_shared_contact_buffer(cheetah_rollout_on_warp):
    # `bench` slices its start states per R: the per-world fields are cut, the buffer all worlds share is kept
    # whole (warp checks its size), and the sliced batch steps as the first envs of the full one do.
    env = cheetah_rollout_on_warp[0]
    actions = jax.random.uniform(jax.random.PRNGKey(3), (4, env.action_size), minval=-1, maxval=1)

    def sliced_and_whole(keys):  # one program
        state = jax.vmap(env.reset)(keys)
        two = bench.per_world_map(env, lambda x: x[:2], state)
        step = jax.vmap(env.step)
        return state, two, step(two, actions[:2]).obs, step(state, actions).obs[:2]

    state, two, two_stepped, whole_stepped = jax.jit(sliced_and_whole)(jax.random.split(jax.random.PRNGKey(2), 4))
    dist = state.sim.pipeline_state._impl.contact__dist
    assert two.obs.shape[0] == 2 and two.sim.pipeline_state._impl.contact__dist.shape == dist.shape == (dist.shape[0],)
    np.testing.assert_allclose(two_stepped, whole_stepped, rtol=0, atol=1e-5)
