"""The action clip: the task sees `clip(a, low, high)`, the agent keeps the sample it drew (SPEC §2)."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import discount_jax as dj
import bench

from discount_jax import cli, envs, networks, resume
from discount_jax import experiment as exp_mod
from discount_jax.train import make_trainer


def test_the_clip_is_the_default_in_every_entry_point():
    assert dj.make_env("probe").clip_actions
    assert dj.StaticConfig(task="probe", total_steps=16, rollout_length=16, num_minibatches=1).make_env().clip_actions
    assert all(scale.env.clip_actions for scale in exp_mod.SCALES.values())
    assert all(preset.env.clip_actions for preset in bench.PRESETS.values())
    assert not dj.make_env("probe", clip_actions=False).clip_actions
    static = dj.StaticConfig(task="probe", total_steps=16, rollout_length=16, num_minibatches=1,
                             env=dj.EnvConfig(clip_actions=False))
    assert not static.make_env().clip_actions
    assert not exp_mod.with_options(exp_mod.SCALES["tiny"], clip_actions=False).env.clip_actions


@pytest.mark.parametrize("command", ["train", "sweep", "bench"])
def test_no_clip_actions_flag_opts_out_and_its_absence_clips(command):
    parser = bench.build_parser() if command == "bench" else cli.build_parser()
    required = {"train": [command, "--task", "probe"], "sweep": [command, "ppo-gamma"], "bench": []}[command]
    base = [*required, "--out", "x"]
    assert parser.parse_args(base).clip_actions is True
    assert parser.parse_args([*base, "--no-clip-actions"]).clip_actions is False


def test_a_bad_clip_value_is_refused_with_the_value():
    with pytest.raises(ValueError, match="clip_actions must be True .* got 'yes'"):
        dj.make_env("probe", clip_actions="yes")
    with pytest.raises(ValueError, match="clip_actions must be True"):
        dj.StaticConfig(task="probe", total_steps=16, rollout_length=16, num_minibatches=1,
                        env=dj.EnvConfig(clip_actions=1))


def test_the_clip_uses_the_task_action_range():
    env = dj.make_env("probe", action_size=3)
    clipped = env.clip(jnp.array([-3.0, 0.25, 7.0]))
    np.testing.assert_array_equal(np.asarray(clipped), [-1.0, 0.25, 1.0])
    raw = dj.make_env("probe", action_size=3, clip_actions=False).clip(jnp.array([-3.0, 0.25, 7.0]))
    np.testing.assert_array_equal(np.asarray(raw), [-3.0, 0.25, 7.0])


# An action with entries inside the humanoids' control range +-0.4, between it and 1 (where Brax's units and the
# reference's give other controls) and beyond 1; halfcheetah's (range [-1, 1]) all beyond its range.
ACTIONS = {"halfcheetah": np.array([3.0, -3.0] * 3),
           "humanoid": np.array([0.1, -0.3, 0.7, -0.9, 1.6, -2.5] * 3)[:17]}  # fmt: skip
ACTIONS["humanoidstandup"] = ACTIONS["humanoid"]
RAW_TOO = ("halfcheetah", "humanoid")  # the tasks whose program also steps the env without the clip
# The humanoids' start lowered by this much (m) in qpos, so that their first step has contact forces (an impact
# cost of 8.2 and 0.15 measured): a foot (humanoid) or the head (standing up) about half a centimetre in the
# floor.  Their reset leaves them 11 and 6 cm above it (only feet, and for standing up a few more geoms, collide).
DROP = {"humanoid": 0.112, "humanoidstandup": 0.07}


@functools.lru_cache(maxsize=None)
def _stepped(task):
    """One program per task (one compile, shared by the tests below): from one reset `S_0`, the env (its
    defaults: the clip, the reference's action units) and, for `RAW_TOO`, the same env without the clip, each
    stepped with `ACTIONS[task]` and with its clip to the action range (the rows of one batched transition)."""
    # MJX's own line-search loop: the same physics as the default's chunks (test_envs), and a shorter compile.
    clipped_env = dj.make_env(task, start_pool=0, mjx_linesearch_chunk=0)
    raw_env = dataclasses.replace(clipped_env, config=clipped_env.config.replace(clip_actions=False))  # one task
    beyond = jnp.asarray(ACTIONS[task], jnp.float32)
    inside = jnp.clip(beyond, clipped_env.task.action_low, clipped_env.task.action_high)
    stepped = (clipped_env, raw_env) if task in RAW_TOO else (clipped_env,)

    def run(key):
        state = clipped_env.reset(key)  # the clip plays no part in a reset: the raw env's start is the same
        if task in DROP:  # MuJoCo's step starts from qpos (the frames before are the reset's, as the hand reads)
            pipeline = state.sim.pipeline_state
            lowered = pipeline.replace(qpos=pipeline.qpos.at[2].add(-DROP[task]))
            state = state.replace(sim=state.sim.replace(pipeline_state=lowered.replace(q=lowered.qpos)))
        both = jnp.stack([beyond, inside])
        rows = [jax.vmap(env.transition, in_axes=(None, 0))(state, both) for env in stepped]
        # MuJoCo's external forces on the bodies after the clipped env's first row, as MJX computes them.
        with jax.numpy_rank_promotion("allow"):
            after = jax.tree.map(lambda x: x[0], rows[0].sim.pipeline_state)
            cfrc_ext = mjx.rne_postconstraint(clipped_env.task.brax_env.sys, after)._impl.cfrc_ext
        return state, rows, cfrc_ext

    start, rows, cfrc_ext = jax.device_get(jax.jit(run)(jax.random.PRNGKey(3)))
    rows = [[jax.tree.map(lambda x, i=i: x[i], r) for i in (0, 1)] for r in rows]  # [env][beyond, inside]
    return clipped_env, raw_env, start, rows, np.asarray(beyond), np.asarray(inside), np.asarray(cfrc_ext, np.float64)


@pytest.mark.mujoco
@pytest.mark.parametrize("task", RAW_TOO)
def test_an_action_beyond_the_range_steps_exactly_as_its_clipped_version(task):
    clipped_env, raw_env, start, ((beyond, inside), (raw_beyond, raw_inside)), raw_action, clipped, _ = _stepped(task)
    low, high = clipped_env.task.action_low, clipped_env.task.action_high
    # In the reference's action units every task's actions are its controls: halfcheetah's range is [-1, 1],
    # humanoid's +-0.4 (Brax's step maps [-1, 1] onto it; the task hands it a / 0.4).
    ctrl = np.asarray(clipped_env.task.brax_env.sys.actuator_ctrlrange)
    np.testing.assert_allclose(ctrl, [[-0.4, 0.4]] * 17 if task == "humanoid" else [[-1.0, 1.0]] * 6)
    np.testing.assert_array_equal(np.stack([low, high], axis=1), ctrl.astype(np.float32))
    assert not np.allclose(raw_action, clipped)  # the action really is out of range
    # With the clip, the action beyond the range is the step of its clipped version, exactly (compared within
    # one env's batched transition: the clip's place in the program changes XLA's fusion, and so float rounding).
    for a, b in zip(jax.tree.leaves(beyond), jax.tree.leaves(inside)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Without the clip, MuJoCo still clamps the control (the same motion) but the task charges its control
    # cost, `w * sum(u^2)`, on the control `u` the raw action gives: the reward differs by exactly that.
    if task == "halfcheetah":  # humanoid's observation holds the actuator forces Brax computes from unclamped u
        np.testing.assert_array_equal(np.asarray(raw_beyond.obs), np.asarray(raw_inside.obs))
    weight = raw_env.task.brax_env._ctrl_cost_weight  # the task's own weight (0.1 for both); u = a here
    extra_cost = weight * float(np.sum(raw_action.astype(np.float64) ** 2) - np.sum(clipped.astype(np.float64) ** 2))
    np.testing.assert_allclose(float(raw_inside.raw_reward - raw_beyond.raw_reward), extra_cost, rtol=1e-4)
    if task == "halfcheetah":  # Gym's HalfCheetah-v2 reward by hand: forward velocity over dt = 5 x 0.01, 0.1 sum(u^2)
        x_before, x_after = (float(s.sim.pipeline_state.x.pos[0, 0]) for s in (start, beyond))
        want = (x_after - x_before) / 0.05 - 0.1 * float(np.sum(clipped.astype(np.float64) ** 2))
        np.testing.assert_allclose(float(beyond.raw_reward), want, rtol=1e-5)


HUMANOIDS = ("humanoid", "humanoidstandup")


def _mass_center_x(task_env, pipeline_state):
    """Gym's `mass_center`: the x of the bodies' mass-weighted centres (`xipos`)."""
    mass = np.asarray(task_env.sys.body_mass, np.float64)
    return float((mass[:, None] * np.asarray(pipeline_state.xipos, np.float64)).sum(0)[0] / mass.sum())


@pytest.mark.mujoco
@pytest.mark.parametrize("task", HUMANOIDS)
def test_in_the_reference_units_a_humanoid_steps_with_the_control_clip_a_04(task):
    env, _, start, ((beyond, inside), *_), action, clipped, cfrc_ext = _stepped(task)
    assert env.task.action_units == "reference"  # the default
    # The reference's Task.step clips the action to Gym's action space, the control range: u = clip(a, +-0.4).
    control = np.clip(action, -0.4, 0.4)
    np.testing.assert_array_equal(clipped, control.astype(np.float32))
    assert np.abs(control - 0.4 * np.clip(action, -1.0, 1.0)).max() > 0.1  # Brax's units would give other controls
    # MuJoCo steps with that control: the one it recorded is clip(a, +-0.4) to float rounding (Brax's step maps
    # the task's a / 0.4 back affinely), for the action and for its clip, which step exactly alike.
    for row in (beyond, inside):
        np.testing.assert_allclose(np.asarray(row.sim.pipeline_state.ctrl), control, rtol=0, atol=1e-7)
    for a, b in zip(jax.tree.leaves(beyond), jax.tree.leaves(inside)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Its reward, by hand from the two states, u and MuJoCo's external forces on the bodies: Gym v2's terms
    # (gym 0.10.8's humanoid.py and humanoidstandup.py), the impact cost min(0.5e-6 sum(cfrc_ext^2), 10) in both.
    brax_env, before, after = env.task.brax_env, start.sim.pipeline_state, beyond.sim.pipeline_state
    ctrl_cost = 0.1 * float(np.sum(control.astype(np.float64) ** 2))
    impact_cost = min(0.5e-6 * float(np.sum(cfrc_ext**2)), 10.0)
    assert 1e-3 < impact_cost < 10.0  # the humanoid touches the ground: a cost, below its cap
    if task == "humanoid":  # 0.25 (mass centre's x after - before) / timestep + 5 - ctrl - impact
        forward = 0.25 * (_mass_center_x(brax_env, after) - _mass_center_x(brax_env, before)) / 0.003
        want = forward + 5.0 - ctrl_cost - impact_cost
    else:  # qpos_z / timestep + 1 - ctrl - impact: Brax's own has z / dt and 0.01 sum(u^2)
        want = float(after.q[2]) / 0.003 + 1.0 - ctrl_cost - impact_cost
    np.testing.assert_allclose(float(beyond.raw_reward), want, rtol=2e-6)
    # Gym's observation ends with cfrc_ext (before our time feature); Brax's leaves it out.
    np.testing.assert_allclose(np.asarray(beyond.obs[-1 - cfrc_ext.size:-1]), cfrc_ext.reshape(-1), rtol=1e-6, atol=1e-3)


def test_in_brax_units_a_humanoid_acts_in_minus_one_to_one_and_brax_rescales():
    env = dj.make_env("humanoid", action_units="brax")
    np.testing.assert_array_equal(env.task.action_low, -1.0)
    np.testing.assert_array_equal(env.task.action_high, 1.0)
    action = jnp.asarray(ACTIONS["humanoid"], jnp.float32)
    assert env.task.brax_action(action) is action  # Brax's step gets it as it is, and makes it 0.4 clip(a, +-1)


def test_the_action_units_leave_the_other_tasks_unchanged():
    # Their controls are their actions in either units: the same range, the action handed to Brax as it is.
    for task in ("halfcheetah", "walker2d", "hopper", "ant"):
        sys = envs.tasks.brax_env(task, "mjx").sys
        ref, brax = (envs.brax_action_range(task, sys, sys.nu, units) for units in ("reference", "brax"))
        np.testing.assert_array_equal(np.stack(ref), np.stack(brax))
        assert not any(envs.takes_controls_brax_rescales(task, units) for units in ("reference", "brax"))
    assert all(envs.takes_controls_brax_rescales(task, "reference") for task in HUMANOIDS)
    # So an env's step is one program in either, which is the same values bit for bit (one task traced).
    programs = []
    for units in ("reference", "brax"):
        env = dj.make_env("hopper", action_units=units, start_pool=0)
        assert env.task.brax_action(action := jnp.zeros(3)) is action
        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        programs.append(str(jax.make_jaxpr(env.transition)(state, jax.ShapeDtypeStruct((3,), jnp.float32))))
    assert programs[0] == programs[1]


def test_the_stored_action_and_log_probability_are_of_the_unclipped_sample():
    static = dj.StaticConfig(task="probe", total_steps=64, rollout_length=64, num_minibatches=1, epochs=1)
    trainer = make_trainer(static)
    hp = dj.hparams("ppo")
    state = jax.jit(trainer.init)(hp, jax.random.PRNGKey(0))
    rolled, batch, _ = jax.jit(trainer.rollout)(state, hp)
    assert np.any(np.abs(np.asarray(batch.action)) > 1.0)  # std = softplus(0) = 0.69: some samples leave [-1, 1]
    actor = networks.Actor(static.make_env().action_size, static.hidden_sizes)
    mean, std, _, _ = actor.apply(rolled.actor_params, batch.obs)
    expected = networks.gaussian_log_prob(batch.action, mean, std)
    np.testing.assert_allclose(np.asarray(batch.log_prob), np.asarray(expected), rtol=1e-6, atol=1e-6)


def _marker(tmp_path, clip_actions):
    """A sweep directory as a sweep with the given clip (None: from before the option existed) leaves it."""
    experiment = exp_mod.load_experiment("ppo-gamma")
    scale = exp_mod.SCALES["tiny"] if clip_actions is None else exp_mod.with_options(
        exp_mod.SCALES["tiny"], clip_actions=clip_actions)  # fmt: skip
    identity = resume.identity([experiment], "tiny", scale)
    if clip_actions is None:  # such a marker also predates the identity's format number
        del identity["scale_values"]["clip_actions"], identity["format"]
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps(identity))
    return experiment, out


@pytest.mark.parametrize("before, now, hint", [(None, True, "did not clip"), (False, True, "did not clip"),
                                               (True, False, "clipped")])  # fmt: skip
def test_a_sweep_refuses_to_resume_across_a_change_of_the_clip(tmp_path, before, now, hint):
    experiment, out = _marker(tmp_path, before)
    identity = resume.identity([experiment], "tiny", exp_mod.with_options(exp_mod.SCALES["tiny"], clip_actions=now))
    with pytest.raises(ValueError, match=f"differs in clip_actions.*its runs {hint} actions.*different runs"):
        resume.prepare(out, identity, resume=True, force=False)


def test_a_sweep_resumes_under_the_same_clip(tmp_path):
    experiment, out = _marker(tmp_path, False)
    identity = resume.identity([experiment], "tiny", exp_mod.with_options(exp_mod.SCALES["tiny"], clip_actions=False))
    resume.prepare(out, identity, resume=True, force=False)  # no error
    assert json.loads((out / "sweep.json").read_text())["scale_values"]["clip_actions"] is False


def test_a_sweep_refuses_to_resume_across_the_action_units_and_says_why(tmp_path):
    experiment, tiny = exp_mod.load_experiment("ppo-gamma"), exp_mod.SCALES["tiny"]
    now, brax = (resume.identity([experiment], "tiny", exp_mod.with_options(tiny, action_units=u))
                 for u in ("reference", "brax"))  # fmt: skip
    assert resume.identity([experiment], "tiny", tiny) == now and now["scale_values"]["action_units"] == "reference"
    out = tmp_path / "sweep"
    out.mkdir()
    marker = out / "sweep.json"
    # Begun before the setting existed (its marker has none): its humanoids acted in Brax's units, and no
    # units now resume it.
    before = json.loads(json.dumps(now))
    del before["scale_values"]["action_units"]
    for identity in (now, brax):
        marker.write_text(json.dumps(before))
        with pytest.raises(ValueError, match="differs in action_units.*begun before the action units were a "
                                             r"setting.*Brax's units \(their control 0.4 clip.*start anew"):  # fmt: skip
            resume.prepare(out, identity, resume=True, force=False)
    # Across a change of the setting: the refusal names the sweep's units and the flag that resumes it.
    marker.write_text(json.dumps(brax))
    with pytest.raises(ValueError, match=r"differs in action_units.*acted in brax units .*0.4 clip\(a, \+-1\).*"
                                         "--action-units brax"):  # fmt: skip
        resume.prepare(out, now, resume=True, force=False)
    resume.prepare(out, brax, resume=True, force=False)  # the same units resume
