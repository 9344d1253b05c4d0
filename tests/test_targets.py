"""SPEC §4 numerics against hand-derived values: returns, TD targets, FHTD shift, gamma^t weights."""

import inspect
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import discount_jax as dj
from discount_jax import config as cfg
from discount_jax import losses, targets, variants


def test_mc_return_bootstraps_from_last_value_and_stops_at_terminals():
    reward = jnp.array([1.0, 2.0, 3.0, 4.0])
    mask = jnp.array([1.0, 0.0, 1.0, 1.0])  # the episode ends after step 1
    g = targets.mc_returns(reward, mask, jnp.asarray(10.0), 0.5)
    # G3 = 4 + .5*10 = 9; G2 = 3 + .5*9 = 7.5; G1 = 2 (terminal); G0 = 1 + .5*2 = 2
    np.testing.assert_allclose(g, [2.0, 2.0, 7.5, 9.0])


def test_td_error_and_gae_with_lambda_zero_is_delta():
    reward, mask = jnp.array([1.0, 1.0]), jnp.array([1.0, 0.0])
    v_t, v_tp1 = jnp.array([0.5, 2.0]), jnp.array([2.0, 7.0])
    delta = targets.td_errors(reward, mask, v_t, v_tp1, 0.9)
    np.testing.assert_allclose(delta, [1.0 + 0.9 * 2.0 - 0.5, 1.0 - 2.0])
    np.testing.assert_allclose(targets.gae(delta, mask, 0.9, 0.0), delta)
    # lambda = 1 with gamma = 0.9: A0 = d0 + .9 * m0 * d1
    np.testing.assert_allclose(targets.gae(delta, mask, 0.9, 1.0), [delta[0] + 0.9 * delta[1], delta[1]], rtol=1e-6)


def test_advantage_normalisation_uses_unbiased_std():
    adv = targets.normalize_advantages(jnp.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(adv, [-1.0, 0.0, 1.0], atol=1e-6)


def test_td_ex_target_averages_real_and_extra_transitions_with_masks():
    reward = jnp.array([[1.0, 2.0, 3.0]])  # j = 0 is the real transition
    mask = jnp.array([[1.0, 0.0, 1.0]])
    v_next = jnp.array([[10.0, 20.0, 30.0]])
    all_three = targets.td_ex_target(reward, mask, v_next, jnp.array([[1.0, 1.0, 1.0]]), 0.5)
    np.testing.assert_allclose(all_three, [((1 + 5) + 2 + (3 + 15)) / 3])
    only_real = targets.td_ex_target(reward, mask, v_next, jnp.array([[1.0, 0.0, 0.0]]), 0.5)
    np.testing.assert_allclose(only_real, [1 + 0.5 * 10])  # N = 0: TD(0)


def test_fhtd_targets_shift_heads_with_v0_zero():
    heads_next = jnp.array([[1.0, 2.0, 3.0]])  # v^1, v^2, v^3 of S'
    y = targets.fhtd_targets(jnp.array([0.5]), jnp.array([1.0]), heads_next)
    np.testing.assert_allclose(y, [[0.5 + 0.0, 0.5 + 1.0, 0.5 + 2.0]])
    y_terminal = targets.fhtd_targets(jnp.array([0.5]), jnp.array([0.0]), heads_next)
    np.testing.assert_allclose(y_terminal, [[0.5, 0.5, 0.5]])


def test_fhtd_head_weights_and_head_selection():
    np.testing.assert_array_equal(targets.fhtd_head_weights(5, jnp.asarray(2), jnp.asarray(1)), [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(targets.fhtd_head_weights(5, jnp.asarray(2), jnp.asarray(2)), [1, 1, 1, 1, 1])
    heads = jnp.array([[10.0, 20.0, 30.0]])
    np.testing.assert_allclose(targets.select_head(heads, jnp.asarray(3)), [30.0])


def test_discount_weights_follow_episode_time_across_a_boundary():
    t = jnp.array([38, 39, 0, 1, 2])  # an episode ends after t = 39 and a new one starts
    w = targets.discount_weights(t, jnp.asarray(0.9))
    np.testing.assert_allclose(w, [0.9**38, 0.9**39, 1.0, 0.9, 0.81], rtol=1e-5)
    np.testing.assert_array_equal(targets.discount_weights(t, jnp.asarray(1.0)), np.ones(5))


# By hand, at gamma_actor = 0.5 and t = 0, 1, 2: (w_t, w'_t) of each algorithm (SPEC §4).
WEIGHTS_AT_HALF = {
    "ppo": ([1, 1, 1], [0, 0, 0]),
    "ppo_td": ([1, 1, 1], [0, 0, 0]),
    "ppo_td_ex": ([1, 1, 1], [0, 0, 0]),
    "ppo_fhtd": ([1, 1, 1], [0, 0, 0]),
    "dis_ppo": ([1, 0.5, 0.25], [0, 0, 0]),
    "aux_ppo": ([1, 0.5, 0.25], [0, 0.5, 0.75]),
}


@pytest.mark.parametrize("name", list(cfg.VARIANTS))
def test_actor_weights_per_variant(name):
    assert name in WEIGHTS_AT_HALF, f"{name}: write its weights by hand in WEIGHTS_AT_HALF"
    want_main, want_aux = WEIGHTS_AT_HALF[name]
    hp = cfg.as_arrays(dj.hparams(name, gamma_actor=0.5))
    main, aux = losses.actor_weights(hp, jnp.array([0, 1, 2]))
    np.testing.assert_allclose(main, want_main, err_msg=name)
    np.testing.assert_allclose(aux, want_aux, err_msg=name)


def _critic_inputs():
    """Four samples, two FHTD heads, one branch successor (weight 0: TD(0)), gamma_C 0.5, H = 1, param 1."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    reward, mask = f32([1.0, -1.0, 0.5, 2.0]), f32([1.0, 1.0, 0.0, 1.0])
    inputs = targets.CriticInputs(
        value=f32([0.5, 1.0, -0.5, 2.0]), heads=f32([[0.2, 0.4], [0.1, -0.3], [0.0, 0.5], [1.0, 1.5]]),
        heads_next=f32([[0.3, 0.6], [-0.2, 0.1], [0.4, 0.4], [0.9, 2.0]]), mc_return=f32([3.0, -2.0, 1.0, 0.0]),
        reward=reward, mask=mask, reward_j=jnp.stack([reward, f32([9.0] * 4)], -1),
        mask_j=jnp.stack([mask, f32([1.0] * 4)], -1),
        value_next_j=f32([[4.0, 7.0], [2.0, 7.0], [6.0, 7.0], [-2.0, 7.0]]), weight_j=f32([[1.0, 0.0]] * 4),
        gamma=f32(0.5), horizon=jnp.asarray(1), fhtd_param=jnp.asarray(1),
    )  # fmt: skip
    return inputs


def _hand_losses(x):
    """Each target's loss on `_critic_inputs` by hand: MC, TD(0) and FHTD's head 1 (`v^0 = 0`: `y = R'`)."""
    v, h = np.asarray(x.value, np.float64), np.asarray(x.heads, np.float64)
    r, m, v_next = np.asarray(x.reward, np.float64), np.asarray(x.mask, np.float64), np.asarray(x.value_next_j)[:, 0]
    return [0.5 * np.mean((v - np.asarray(x.mc_return)) ** 2), 0.5 * np.mean((v - (r + 0.5 * m * v_next)) ** 2),
            0.5 * np.mean((h[:, 0] - r) ** 2)]  # fmt: skip


def test_each_critic_target_is_its_row_of_the_table_and_one_call_mixes_them():
    x = _critic_inputs()
    assert list(targets.CRITIC_TARGETS) == ["mc", "td", "fhtd"]
    mixed = jax.vmap(targets.critic_target_loss, (0, None))(jnp.arange(3), x)  # one program, three rows
    np.testing.assert_allclose(mixed, _hand_losses(x), rtol=1e-6)
    # The value head trains under a target of the value head, not under FHTD's (its heads train instead).
    d_value = jax.vmap(jax.grad(lambda v, i: targets.critic_target_loss(i, x._replace(value=v))), (None, 0))
    grads = np.asarray(d_value(x.value, jnp.arange(3)))
    np.testing.assert_allclose(grads[0], (np.asarray(x.value) - np.asarray(x.mc_return)) / 4, rtol=1e-6)
    np.testing.assert_array_equal(grads[2], 0.0)
    # The advantage reads the value head, or FHTD's head H.
    read = jax.vmap(targets.advantage_value, (0, None, None, None))(jnp.arange(3), x.value, x.heads, jnp.asarray(2))
    np.testing.assert_array_equal(read, np.stack([x.value, x.value, x.heads[:, 1]]))
    # A program without heads holds no FHTD run: the value rows stand as they are.
    headless = x._replace(heads=jnp.zeros((4, 0)), heads_next=jnp.zeros((4, 0)))
    got = [targets.critic_target_loss(i, headless) for i in (0, 1)]
    np.testing.assert_allclose(got, _hand_losses(x)[:2], rtol=1e-6)


def test_a_new_part_is_one_row_of_its_table(monkeypatch):
    x, t, gamma = _critic_inputs(), jnp.array([0, 1, 3]), jnp.asarray(0.5)
    half_mc = targets.CriticTarget(value_target=lambda x: 0.5 * x.mc_return)
    monkeypatch.setitem(targets.CRITIC_TARGETS, "half_mc", half_mc)
    want = 0.5 * np.mean((np.asarray(x.value) - 0.5 * np.asarray(x.mc_return)) ** 2)
    got = jax.vmap(targets.critic_target_loss, (0, None))(jnp.arange(4), x)
    np.testing.assert_allclose(got, _hand_losses(x) + [want], rtol=1e-6)  # the rows before it unchanged
    monkeypatch.setitem(targets.ACTOR_WEIGHTINGS, "sqrt", lambda t, g: jnp.sqrt(t + 1.0))
    got = jax.vmap(targets.actor_weighting, (0, None, None))(jnp.arange(6), t, gamma)
    np.testing.assert_allclose(got[-1], np.sqrt([1.0, 2.0, 4.0]), rtol=1e-6)
    np.testing.assert_allclose(got[1], [1.0, 0.5, 0.125], rtol=1e-6)  # discount, where it was
    with pytest.raises(ValueError, match="either a value_target or a head_loss"):
        targets.CriticTarget()
    with pytest.raises(ValueError, match="either a value_target or a head_loss"):
        targets.CriticTarget(value_target=targets.mc_target, head_loss=targets.fhtd_loss)


def test_clipped_surrogate():
    log_old = jnp.zeros(3)
    log_new = jnp.log(jnp.array([1.5, 0.5, 1.1]))
    adv = jnp.array([1.0, -1.0, 2.0])
    got = losses.clipped_surrogate(log_new, log_old, adv, 0.2)
    np.testing.assert_allclose(got, [1.2, -0.8, 2.2], rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(algorithm="trpo"), "unknown algorithm 'trpo'"),
        (dict(gamma_critic=1.5), "gamma_critic = 1.5"),
        (dict(gamma_actor=-0.1), "gamma_actor"),
        (dict(algorithm="ppo_fhtd", horizon=0), "horizon = 0"),
        (dict(algorithm="ppo_fhtd", fhtd_param=3), "fhtd_param = 3"),
        (dict(algorithm="ppo_td_ex", n_extra=-1), "n_extra = -1"),
        (dict(algorithm="ppo", n_extra=2), "n_extra = 2.*unless the algorithm is ppo_td_ex"),
        (dict(lr_actor=0.0), "lr_actor = 0.0"),
        (dict(critic_lr_ratio=-1.0), "critic_lr_ratio"),
        (dict(flip_t0=-3), "flip_t0"),
    ],
)
def test_bad_hyper_parameters_raise(kwargs, match):
    kwargs = dict(kwargs)
    algorithm = kwargs.pop("algorithm", "ppo")
    with pytest.raises(ValueError, match=match):
        dj.hparams(algorithm, **kwargs)


# A value each bound of `config.BOUNDS` refuses: a new bound needs one here.
OUTSIDE = {"unit": 1.5, "positive": 0.0, "1 or 2": 3, ">= 1": 0, ">= 0": -1}


def test_every_declared_hyper_parameter_is_checked_by_its_bound_and_defaults_as_declared():
    # HParams' fields: the algorithm, the declared knobs (`hparams`' keywords, in order) and the variant row's.
    row = dj.hparams("ppo")
    assert set(cfg.HPARAM_FIELDS) == {"algorithm", *cfg.HPARAM_KWARGS, *variants.traced_fields(variants.VARIANTS["ppo"], 0.99)}
    assert tuple(inspect.signature(dj.hparams).parameters)[1:] == cfg.HPARAM_KWARGS
    assert set(OUTSIDE) == set(cfg.BOUNDS)
    for knob in cfg.KNOBS:
        same = dj.hparams("ppo", **{knob.name: knob.default})  # the declared default is `hparams`' own
        assert all(np.array_equal(getattr(same, f), getattr(row, f)) for f in cfg.HPARAM_FIELDS), knob.name
        if knob.bound is None:
            assert knob.choices and cfg.NAMED_FIELDS[knob.name] == knob.choices
            continue
        bad = OUTSIDE[knob.bound]
        dtype = np.int32 if knob.name in cfg.INT_FIELDS else np.float32
        with pytest.raises(ValueError, match=re.escape(f"{knob.name} = {bad} is not allowed: {knob.allowed}")):
            dj.check_hparams(row.replace(**{knob.name: np.asarray(bad, dtype)}))


def test_bounds_from_the_static_config_and_inside_stacked_grids():
    static = dj.StaticConfig(task="probe", total_steps=64, rollout_length=32, num_minibatches=2, h_max=4, n_max=2)
    dj.check_hparams(dj.hparams("ppo_fhtd", horizon=4), static)
    with pytest.raises(ValueError, match="horizon = 5.*h_max = 4"):
        dj.check_hparams(dj.hparams("ppo_fhtd", horizon=5), static)
    with pytest.raises(ValueError, match="n_extra = 3.*n_max = 2"):
        dj.check_hparams(dj.hparams("ppo_td_ex", n_extra=3), static)
    dj.check_hparams(dj.hparams("ppo", flip_t0=10), static)  # the flip is no shape: any program takes it
    grid = dj.stack_hparams([dj.hparams("ppo"), dj.hparams("ppo_fhtd", horizon=9), dj.hparams("ppo")])
    with pytest.raises(ValueError, match=r"horizon = 9 \(grid index \[1\]\)"):
        dj.check_hparams(grid, static)
    bad = dj.stack_hparams([dj.hparams("ppo"), dj.hparams("ppo")])
    bad = bad.replace(lr_actor=np.array([3e-4, -1.0], np.float32))
    with pytest.raises(ValueError, match=r"lr_actor = -1.0 \(grid index \[1\]\)"):
        dj.check_hparams(bad)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(task="pong"), "unknown task 'pong'"),
        (dict(env={"backend": "brax"}), "env must be an envs.EnvConfig, got {'backend': 'brax'}"),
        (dict(total_steps=100, rollout_length=64), "total_steps = 100 must be a multiple"),
        (dict(rollout_length=0), "rollout_length"),
        (dict(rollout_length=48, num_minibatches=32), "multiple of num_minibatches"),
        (dict(h_max=-1), "h_max"),
    ],
)
def test_bad_static_config_raises(kwargs, match):
    base = dict(task="probe", total_steps=2048, rollout_length=64, num_minibatches=2)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        dj.StaticConfig(**base)


def test_bad_seeds_raise():
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        dj.run("probe", seeds=0, total_steps=64, rollout_length=32, num_minibatches=2)
    with pytest.raises(ValueError, match="unknown option 'learning_rate'"):
        dj.run("probe", seeds=1, learning_rate=1e-3)
