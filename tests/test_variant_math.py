"""SPEC §2-§5 numerics of every variant, against hand computations on the probe chain and on hand-built batches.

What this file pins, each against a naive formula in float64 numpy:

- the critic target of each variant (PPO, DisPPO, AuxPPO: the MC return; PPO-TD, TD-Ex, FHTD: bootstrapped
  targets), its loss and its gradient (no gradient through the target);
- PPO-TD / TD-Ex targets recomputed with the critic of the current minibatch, not frozen per iteration;
- the advantages of `make_batch`: PPO's `delta(gamma_critic)`, TD-Ex's `delta(1)`, FHTD's head `H` (both
  parameterisations), normalised with mean 0 and std ddof=1; the MC return's bootstrap `G_K = v(S_K)`;
- TD-Ex's target inside an `n_max` program: successors' normalised observations, masks, `n_extra` weights;
- the observation normaliser: pooled-moment update, epsilon 1e-8 inside the square root, clip to [-10, 10],
  each main-trajectory observation counted once then normalised with the updated statistics, branch
  successors normalised with the statistics S_{t+1} is normalised with and never counted;
- episode metrics: discounted return `sum_k gamma^k r_{k+1}` of the original reward on a flipped task, with
  `t` the step the action was taken at, the 10-episode metric window and the 100-episode selection ring;
- AuxPPO: both ratios against pi_old, the approximate KL (and the gate) of the main head only, the aux
  term's gradient in the trunk and the aux head and never in the main head;
- DisPPO's stored step `t` is S_t's; the critic's Adam step uses `lr_critic = critic_lr_ratio * lr_actor`.

Precision: float32 throughout, matmuls at full float32 (tests/conftest.py).  The hand values reuse the
library's network forward passes (not under test here) and do the rest in float64, so the tolerances
(rtol 1e-5 on losses, 1e-4 on normalised quantities) cover float32 rounding of a few operations.  Where a
wrong variant could come close, the test also checks that it lands farther away than the tolerance.
"""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax import lax

import discount_jax as dj
from discount_jax import config as cfg
from discount_jax import losses, networks
from discount_jax.episodes import EpisodeStats
from variant_configs import hparams_of, row_configs

LENGTH = 5  # probe episodes: t = 0..4, terminal after the fifth step
K, E = 32, 2  # rollout length, envs per run: 2 x 6 episodes finish in one rollout
FLIP_T0 = 2  # the learning reward is -r for actions taken at t > 2
STATIC = dj.StaticConfig(
    task="probe", rollout_length=K, num_envs=E, num_minibatches=2, epochs=1, total_steps=K * E,
    h_max=3, n_max=3, env=dj.EnvConfig(task_kwargs=(("length", LENGTH),)),
)  # fmt: skip
PRIOR_COUNT, EPS, CLIP = 1e-4, 1e-8, 10.0  # SPEC §2 and the normaliser's initial pseudo-count (mean 0, var 1)


def _hp(algorithm, **kwargs):
    kwargs.setdefault("flip_t0", FLIP_T0)
    return cfg.as_arrays(cfg.hparams(algorithm, **kwargs))


# Every rollout below starts from the same state and key with the same actor: one trajectory, one
# compiled rollout (the hyper-parameters are traced), different batches.
ROLLOUT_HP = {
    "ppo": _hp("ppo", gamma_critic=0.9, gamma=0.8),
    "ppo_td": _hp("ppo_td", gamma_critic=0.9, lr_actor=1e-2),
    "ppo_td_ex": _hp("ppo_td_ex", gamma_critic=0.9, n_extra=1, lr_actor=1e-2),
    "fhtd_1": _hp("ppo_fhtd", horizon=2, fhtd_param=1),
    "fhtd_2": _hp("ppo_fhtd", horizon=2, fhtd_param=2),
    "dis_ppo": _hp("dis_ppo", gamma_critic=0.9, gamma_actor=0.7),
}


def f64(x):
    return np.asarray(x, np.float64)


def _normalize_adv(adv):
    return (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)


def _gaussian_log_prob(action, mean, std):
    action, mean, std = f64(action), f64(mean), f64(std)
    z = (action - mean) / std
    return np.sum(-0.5 * z * z - np.log(std) - 0.5 * np.log(2 * np.pi), axis=-1)


def _surrogate(log_prob, log_prob_old, adv, eps=0.2):
    ratio = np.exp(log_prob - log_prob_old)
    return np.minimum(ratio * adv, np.clip(ratio, 1 - eps, 1 + eps) * adv)


def _by_step(x):
    """A flat `[K * E, ...]` batch field as `[K, E, ...]` (the rollout's order)."""
    return f64(x).reshape((K, E) + np.shape(x)[1:])


# --------------------------------------------------------------------------- shared compiled programs


def _compiled(module):
    """A module's `init`/`apply` and the losses on it, each compiled once (eager op-by-op is slower here)."""
    critic_loss = lambda p, b, hp: losses.critic_loss(p, module.apply, b, hp)[0]
    actor_loss = lambda p, b, hp: losses.actor_loss(p, module.apply, b, hp)
    return types.SimpleNamespace(
        init=jax.jit(module.init), apply=jax.jit(module.apply),
        critic_loss=jax.jit(critic_loss), critic_grad=jax.jit(jax.grad(critic_loss)),
        actor_loss=jax.jit(actor_loss), actor_grad=jax.jit(jax.grad(lambda p, b, hp: actor_loss(p, b, hp)[0])),
    )  # fmt: skip


@pytest.fixture(scope="module")
def program():
    trainer = dj.make_trainer(STATIC)
    env = STATIC.make_env()
    return dict(
        trainer=trainer,
        env=env,
        init=jax.jit(trainer.init),
        rollout=jax.jit(trainer.rollout),
        update_step=jax.jit(trainer.update_step),
        learn=jax.jit(trainer.learn),
        critic=_compiled(networks.Critic(STATIC.h_max, STATIC.hidden_sizes)),
        actor=_compiled(networks.Actor(env.action_size, STATIC.hidden_sizes)),
    )


def _spread_critic(params, key):
    """Value and FHTD heads of order 1 and distinct (the init's 1e-3 scale would hide wrong heads)."""
    p = dict(params["params"])
    k_value, k_heads = jax.random.split(key)
    value, heads = p["value"], p["fhtd_heads"]
    p["value"] = {
        "kernel": 0.3 * jax.random.normal(k_value, value["kernel"].shape),
        "bias": jnp.full_like(value["bias"], 0.2),
    }
    p["fhtd_heads"] = {
        "kernel": 0.3 * jax.random.normal(k_heads, heads["kernel"].shape),
        "bias": jnp.linspace(-0.3, 0.3, heads["bias"].shape[0]),
    }
    return {**params, "params": p}


@pytest.fixture(scope="module")
def start(program):
    state = program["init"](ROLLOUT_HP["ppo"], jax.random.PRNGKey(0))
    return state.replace(critic_params=_spread_critic(state.critic_params, jax.random.PRNGKey(1)))


@pytest.fixture(scope="module")
def rollouts(program, start):
    out = {name: program["rollout"](start, hp) for name, hp in ROLLOUT_HP.items()}
    actions = [np.asarray(batch.action) for _, batch, _ in out.values()]
    assert all(np.array_equal(a, actions[0]) for a in actions), "the rollouts must share one trajectory"
    return out


@pytest.fixture(scope="module")
def trajectory(program, start, rollouts):
    """The main trajectory replayed outside the trainer: raw S_t, t, raw S_{t+1}, r, r', done, `[K, E, ...]`."""
    env = program["env"]
    actions = jnp.asarray(_by_step(rollouts["ppo"][1].action), jnp.float32)

    def step(s, a):
        nxt = jax.vmap(env.step)(s, a)
        return nxt, (s.obs, s.t, nxt.obs, nxt.raw_reward, nxt.reward, nxt.done)

    _, (obs, t, next_obs, raw, learning, done) = jax.jit(lambda s, a: lax.scan(step, s, a))(start.env_state, actions)
    t = np.asarray(t)
    # The probe's episodes all last LENGTH steps and both envs start at t = 0.
    np.testing.assert_array_equal(t, np.broadcast_to((np.arange(K) % LENGTH)[:, None], (K, E)))
    return dict(obs=f64(obs), t=t, next_obs=f64(next_obs), raw=f64(raw), learning=f64(learning), done=f64(done))


def _np_update(stats, x):
    """Pooled moments of the statistics' pseudo-sample and the batch `x [n, d]` (exact, not incremental)."""
    mean, var, count = stats
    n = x.shape[0]
    total = count + n
    new_mean = (count * mean + x.sum(axis=0)) / total
    new_var = (count * (var + (mean - new_mean) ** 2) + ((x - new_mean) ** 2).sum(axis=0)) / total
    return new_mean, new_var, total


def _np_normalize(stats, x):
    mean, var, _ = stats
    return np.clip((x - mean) / np.sqrt(var + EPS), -CLIP, CLIP)


@pytest.fixture(scope="module")
def hand_stats(start, trajectory):
    """`stats[k]`: the normaliser after S_0..S_k were each counted once (S_0 at init, S_{k+1} at step k)."""
    d = trajectory["obs"].shape[-1]
    stats = [_np_update((np.zeros(d), np.ones(d), PRIOR_COUNT), f64(start.env_state.obs))]
    for k in range(K):
        stats.append(_np_update(stats[-1], trajectory["next_obs"][k]))
    return stats


def _values(critic, params, obs):
    value, heads = critic.apply(params, jnp.asarray(obs, jnp.float32))
    return f64(value), f64(heads)


# --------------------------------------------------------------------------- 1. critic targets


def _linear_critic(params, obs):
    """A critic whose loss and gradient are easy by hand: `v = obs.w + b`, `heads = obs @ W`."""
    return obs @ params["w"] + params["b"], obs @ params["W"]


_linear_critic_loss_and_grad = jax.jit(
    jax.value_and_grad(lambda p, b, hp: losses.critic_loss(p, _linear_critic, b, hp)[0])
)  # h_max = 3: the columns of W


def _hand_batch(rng, batch=4, obs_size=2, n_max=2):
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return losses.Transitions(
        obs=f32(rng.normal(size=(batch, obs_size))),
        action=f32(rng.normal(size=(batch, 1))),
        log_prob=f32(rng.normal(size=batch)),
        reward=f32(rng.normal(size=batch)),
        mask=f32(np.resize([1.0, 0.0, 1.0, 1.0], batch)),
        next_obs=f32(rng.normal(size=(batch, obs_size))),
        t=jnp.asarray(rng.integers(0, 20, batch), jnp.int32),
        mc_return=f32(rng.normal(size=batch) + 3.0),  # far from every bootstrapped target
        advantage=f32(rng.normal(size=batch)),
        extra_reward=f32(rng.normal(size=(batch, n_max))),
        extra_mask=f32(rng.integers(0, 2, (batch, n_max))),
        extra_next_obs=f32(rng.normal(size=(batch, n_max, obs_size))),
    )


def _hand_critic_loss_and_grad(params, b, hp, h_max):
    """`0.5 mean (v - y)^2` (FHTD: mean over trained heads) and its gradient with `y` held fixed."""
    p = {k: f64(v) for k, v in params.items()}
    obs, next_obs, extra_obs = f64(b.obs), f64(b.next_obs), f64(b.extra_next_obs)
    r, m, er, em = f64(b.reward), f64(b.mask), f64(b.extra_reward), f64(b.extra_mask)
    v = obs @ p["w"] + p["b"]
    heads, heads_next = obs @ p["W"], next_obs @ p["W"]
    target = cfg.VARIANTS[cfg.ALGORITHMS[int(hp.algorithm)]].critic_target  # the row's, pinned in test_variants
    gamma = float(hp.gamma_critic)
    grad = {k: np.zeros_like(x) for k, x in p.items()}
    if target == "fhtd":
        trained = [i for i in range(h_max) if int(hp.fhtd_param) == 2 or i + 1 <= int(hp.horizon)]
        loss = 0.0
        for i in trained:
            y = r + m * (heads_next[:, i - 1] if i > 0 else 0.0)  # v^0 = 0
            loss += 0.5 * np.mean((heads[:, i] - y) ** 2) / len(trained)
            grad["W"][:, i] = np.mean((heads[:, i] - y)[:, None] * obs, axis=0) / len(trained)
        return loss, grad
    if target == "mc":
        y = f64(b.mc_return)
    elif target == "td":  # PPO-TD is TD-Ex with n_extra = 0: the real transition and successors 0 .. n_extra - 1
        terms = [r + gamma * m * (next_obs @ p["w"] + p["b"])]
        for j in range(int(hp.n_extra)):
            terms.append(er[:, j] + gamma * em[:, j] * (extra_obs[:, j] @ p["w"] + p["b"]))
        y = np.mean(terms, axis=0)
    else:
        raise AssertionError(f"critic target {target!r}: write its loss and gradient by hand here")
    grad["w"] = np.mean((v - y)[:, None] * obs, axis=0)
    grad["b"] = np.mean(v - y)
    return 0.5 * np.mean((v - y) ** 2), grad


# Every row of the variant table (FHTD in both parameterisations), and TD-Ex with two successors.
CRITIC_CASES = {
    **row_configs(gamma_critic=0.9, gamma_actor=0.5, horizon=2, n_extra=1),
    "ppo_td_ex_n2": dict(algorithm="ppo_td_ex", gamma_critic=0.9, n_extra=2),
}


@pytest.mark.parametrize("case", list(CRITIC_CASES))
def test_critic_loss_and_gradient_use_each_variants_target(case):
    hp = cfg.as_arrays(hparams_of(CRITIC_CASES[case]))
    rng = np.random.default_rng(0)
    batch = _hand_batch(rng)
    h_max = 3
    params = {
        "w": jnp.asarray(rng.normal(size=2), jnp.float32),
        "b": jnp.asarray(0.3, jnp.float32),
        "W": jnp.asarray(rng.normal(size=(2, h_max)), jnp.float32),
    }
    loss, grad = _linear_critic_loss_and_grad(params, batch, hp)
    want_loss, want_grad = _hand_critic_loss_and_grad(params, batch, hp, h_max)
    np.testing.assert_allclose(float(loss), want_loss, rtol=1e-5, err_msg=f"{case}: critic loss")
    for name in params:
        np.testing.assert_allclose(f64(grad[name]), want_grad[name], rtol=1e-5, atol=1e-6, err_msg=f"{case}: d/d{name}")
    # The batch tells MC from bootstrapped targets apart: the other kind of target gives another loss.
    other = "ppo_td" if cfg.VARIANTS[CRITIC_CASES[case]["algorithm"]].critic_target == "mc" else "ppo"
    other_hp = cfg.as_arrays(cfg.hparams(other, gamma_critic=0.9))
    other_loss, _ = _hand_critic_loss_and_grad(params, batch, other_hp, h_max)
    assert abs(other_loss - want_loss) > 1e-2


# --------------------------------------------------------------------------- 2. targets per minibatch


def _hand_td_loss(critic, critic_params, b, gamma, n_extra):
    """`0.5 mean (v(S) - y)^2`, `y = mean over j <= n_extra of R^j + gamma m^j v(S^j)` (j = 0: the real one)."""
    v, _ = _values(critic, critic_params, b.obs)
    v_next, _ = _values(critic, critic_params, b.next_obs)
    v_extra, _ = _values(critic, critic_params, b.extra_next_obs)
    terms = [f64(b.reward) + gamma * f64(b.mask) * v_next]
    for j in range(n_extra):
        terms.append(f64(b.extra_reward[:, j]) + gamma * f64(b.extra_mask[:, j]) * v_extra[:, j])
    y = np.mean(terms, axis=0)
    return 0.5 * np.mean((v - y) ** 2)


def _minibatch(batch, size=32):
    return jax.tree.map(lambda x: x[:size], batch)


@pytest.mark.parametrize("name", ["ppo_td", "ppo_td_ex"])
def test_td_targets_use_the_critic_of_the_current_minibatch(program, rollouts, name):
    hp = ROLLOUT_HP[name]
    rolled, batch, _ = rollouts[name]
    mb = _minibatch(batch)
    critic, step = program["critic"], program["update_step"]
    gamma, n_extra = float(hp.gamma_critic), int(hp.n_extra)
    carry0 = (rolled.actor_params, rolled.critic_params, rolled.actor_opt, rolled.critic_opt)
    carry1, (loss1, _, _, _) = step(carry0, mb, hp)
    _, (loss2, _, _, _) = step(carry1, mb, hp)
    critic0, critic1 = carry0[1], carry1[1]
    np.testing.assert_allclose(float(loss1), _hand_td_loss(critic, critic0, mb, gamma, n_extra), rtol=1e-5,
                               err_msg="first step: target from the rollout's critic")  # fmt: skip
    want2 = _hand_td_loss(critic, critic1, mb, gamma, n_extra)
    np.testing.assert_allclose(float(loss2), want2, rtol=1e-5, err_msg="second step: target from the stepped critic")
    # Targets frozen at the rollout's critic would give a clearly different second loss.
    v1, _ = _values(critic, critic1, mb.obs)
    v0_next, _ = _values(critic, critic0, mb.next_obs)
    v0_extra, _ = _values(critic, critic0, mb.extra_next_obs)
    frozen = [f64(mb.reward) + gamma * f64(mb.mask) * v0_next]
    frozen += [f64(mb.extra_reward[:, j]) + gamma * f64(mb.extra_mask[:, j]) * v0_extra[:, j] for j in range(n_extra)]
    assert abs(0.5 * np.mean((v1 - np.mean(frozen, axis=0)) ** 2) - want2) > 1e-3 * want2


# --------------------------------------------------------------------------- 3-4. make_batch


def _hand_advantage(critic, params, batch, gamma, head=None):
    """Normalised `R' + gamma m v(S') - v(S)` per sample (lambda = 0); `head`: FHTD's `v^head`."""
    v, heads = _values(critic, params, batch.obs)
    v_next, heads_next = _values(critic, params, batch.next_obs)
    if head is not None:
        v, v_next = heads[:, head - 1], heads_next[:, head - 1]
    return _normalize_adv(f64(batch.reward) + gamma * f64(batch.mask) * v_next - v)


def test_td_ex_advantage_uses_discount_one_whatever_gamma_critic(program, rollouts):
    rolled, batch, _ = rollouts["ppo_td_ex"]
    assert float(ROLLOUT_HP["ppo_td_ex"].gamma_critic) < 1.0
    want = _hand_advantage(program["critic"], rolled.critic_params, batch, 1.0)
    np.testing.assert_allclose(f64(batch.advantage), want, rtol=1e-4, atol=1e-5)
    wrong = _hand_advantage(program["critic"], rolled.critic_params, batch, float(ROLLOUT_HP["ppo_td_ex"].gamma_critic))
    assert np.max(np.abs(wrong - want)) > 1e-2


@pytest.mark.parametrize("name", ["fhtd_1", "fhtd_2"])
def test_fhtd_advantage_reads_head_h_for_both_parameterisations(program, rollouts, name):
    rolled, batch, _ = rollouts[name]
    horizon = int(ROLLOUT_HP[name].horizon)
    want = _hand_advantage(program["critic"], rolled.critic_params, batch, 1.0, head=horizon)
    np.testing.assert_allclose(f64(batch.advantage), want, rtol=1e-4, atol=1e-5)
    for other in range(1, STATIC.h_max + 1):
        if other != horizon:
            wrong = _hand_advantage(program["critic"], rolled.critic_params, batch, 1.0, head=other)
            assert np.max(np.abs(wrong - want)) > 1e-2, other


def test_mc_return_bootstraps_from_the_critic_value_of_s_k(program, rollouts):
    rolled, batch, _ = rollouts["ppo"]
    gamma = float(ROLLOUT_HP["ppo"].gamma_critic)
    reward, mask = _by_step(batch.reward), _by_step(batch.mask)
    bootstrap, _ = _values(program["critic"], rolled.critic_params, rolled.obs)  # v(S_K), [E]
    v_last, _ = _values(program["critic"], rolled.critic_params, _by_step(batch.next_obs)[-1])
    np.testing.assert_allclose(bootstrap, v_last, rtol=1e-6)  # S_K is the last stored S_{t+1}
    assert np.all(mask[-1] == 1.0) and np.all(np.abs(bootstrap) > 1e-2)  # the bootstrap matters here
    want = np.zeros((K, E))
    for e in range(E):
        g = bootstrap[e]
        for k in reversed(range(K)):
            g = reward[k, e] + gamma * mask[k, e] * g
            want[k, e] = g
    np.testing.assert_allclose(_by_step(batch.mc_return), want, rtol=1e-5, atol=1e-5)


def test_ppo_advantage_is_normalised_delta_of_gamma_critic(program, rollouts):
    rolled, batch, _ = rollouts["ppo"]
    gamma = float(ROLLOUT_HP["ppo"].gamma_critic)
    want = _hand_advantage(program["critic"], rolled.critic_params, batch, gamma)
    np.testing.assert_allclose(f64(batch.advantage), want, rtol=1e-4, atol=1e-5)
    assert abs(np.mean(f64(batch.advantage))) < 1e-5 and abs(np.std(f64(batch.advantage), ddof=1) - 1.0) < 1e-5
    wrong = _hand_advantage(program["critic"], rolled.critic_params, batch, 1.0)
    assert np.max(np.abs(wrong - want)) > 1e-2


# --------------------------------------------------------------------------- 5. TD-Ex inside an n_max program


def test_td_ex_successors_are_normalised_with_the_statistics_of_s_tp1(rollouts, trajectory, hand_stats):
    _, batch, _ = rollouts["ppo_td_ex"]
    t = trajectory["t"]
    # The probe's successor of S_t, whatever the action: position t + 1, same context, time (t + 1) / 1000.
    successor = trajectory["obs"].copy()
    successor[..., 0] = (t + 1) / LENGTH
    successor[..., -1] = (t + 1) / 1000.0
    successor = np.broadcast_to(successor[:, :, None], (K, E, STATIC.n_max, successor.shape[-1]))
    stored = _by_step(batch.extra_next_obs)
    # [choice, train.py] the statistics that S_{t+1} is normalised with (after the main step counted S_{t+1}),
    # so every term of the TD-Ex average sees one normalisation; successors themselves are never counted.
    for k in range(K):
        want = _np_normalize(hand_stats[k + 1], successor[k])
        np.testing.assert_allclose(stored[k], want, rtol=1e-4, atol=1e-4, err_msg=f"step {k}")
    # With the statistics before the main step's update they would read differently: the choice is visible.
    early = np.stack([_np_normalize(hand_stats[k], successor[k]) for k in range(K)])
    assert np.max(np.abs(early - stored)) > 1e-2
    # Masks: a successor is terminal exactly when S_{t+1} is the episode's last state (t + 1 = LENGTH).
    want_mask = np.broadcast_to((t + 1 < LENGTH).astype(np.float64)[:, :, None], (K, E, STATIC.n_max))
    np.testing.assert_array_equal(_by_step(batch.extra_mask), want_mask)


def test_td_ex_target_averages_the_real_transition_and_the_first_n_extra_successors(program, rollouts):
    rolled, batch, _ = rollouts["ppo_td_ex"]
    hp = ROLLOUT_HP["ppo_td_ex"]
    assert int(hp.n_extra) == 1 < STATIC.n_max
    # The padded successors are real transitions with other rewards: counting them would move the target.
    assert np.max(np.abs(f64(batch.extra_reward[:, 1:]) - f64(batch.extra_reward[:, :1]))) > 1e-2
    critic = program["critic"]
    loss = critic.critic_loss(rolled.critic_params, batch, hp)
    want = _hand_td_loss(critic, rolled.critic_params, batch, float(hp.gamma_critic), 1)
    np.testing.assert_allclose(float(loss), want, rtol=1e-5, err_msg="TD-Ex target: real transition and successor 0")
    every = _hand_td_loss(critic, rolled.critic_params, batch, float(hp.gamma_critic), STATIC.n_max)
    assert abs(every - want) > 1e-3 * want


# --------------------------------------------------------------------------- 6. observation normaliser


def test_normalizer_update_is_the_pooled_mean_and_variance():
    rng = np.random.default_rng(1)
    scale, shift = np.array([1.0, 10.0, 0.01]), np.array([0.0, 5.0, -1.0])
    x1, x2 = rng.normal(size=(5, 3)) * scale + shift, rng.normal(size=(3, 3)) * scale + shift
    got = networks.Normalizer.create(3).update(jnp.asarray(x1, jnp.float32)).update(jnp.asarray(x2, jnp.float32))
    data = np.concatenate([x1, x2])
    total = PRIOR_COUNT + len(data)
    mean = data.sum(axis=0) / total  # the prior pseudo-sample has mean 0 and variance 1
    var = (PRIOR_COUNT * (1.0 + mean**2) + ((data - mean) ** 2).sum(axis=0)) / total
    np.testing.assert_allclose(f64(got.mean), mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(f64(got.var), var, rtol=1e-5)
    np.testing.assert_allclose(float(got.count), total, rtol=1e-6)


def test_normalizer_adds_epsilon_inside_the_square_root_and_clips_at_ten():
    norm = networks.Normalizer.from_moments(
        mean=jnp.asarray([0.0, 0.0, 1.0, 1.0]), var=jnp.asarray([0.0, 0.0, 4.0, 4.0]), count=1.0
    )
    x = np.array([[3e-4, 1.0, 5.0, -100.0]])
    got = norm.normalize(jnp.asarray(x, jnp.float32))
    mean, var = np.array([0.0, 0.0, 1.0, 1.0]), np.array([0.0, 0.0, 4.0, 4.0])
    want = np.clip((x - mean) / np.sqrt(var + EPS), -CLIP, CLIP)  # [3, 10 (clipped from 1e4), 2, -10 (from -50.5)]
    np.testing.assert_allclose(f64(got), want, rtol=1e-5)


def test_rollout_counts_each_main_observation_once_then_normalises_it(start, rollouts, trajectory, hand_stats):
    # S_0: counted at init, stored normalised with the statistics that include it.
    for field, want in zip(("mean", "var", "count"), hand_stats[0]):
        np.testing.assert_allclose(f64(getattr(start.normalizer, field)), want, rtol=1e-5, atol=1e-7, err_msg=field)
    rolled, batch, _ = rollouts["ppo"]
    obs, next_obs = _by_step(batch.obs), _by_step(batch.next_obs)
    for k in range(K):
        np.testing.assert_allclose(obs[k], _np_normalize(hand_stats[k], trajectory["obs"][k]), rtol=1e-4, atol=1e-4,
                                   err_msg=f"S_t at step {k}")  # fmt: skip
        np.testing.assert_allclose(next_obs[k], _np_normalize(hand_stats[k + 1], trajectory["next_obs"][k]),
                                   rtol=1e-4, atol=1e-4, err_msg=f"S_t+1 at step {k}")  # fmt: skip
    # Every main observation once (S_0..S_K of E envs), branch successors never: the same statistics with TD-Ex.
    assert np.isclose(hand_stats[-1][2], PRIOR_COUNT + E * (K + 1))
    for name in ("ppo", "ppo_td_ex"):
        final = rollouts[name][0].normalizer
        for field, want in zip(("mean", "var", "count"), hand_stats[-1]):
            got = f64(getattr(final, field))
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7, err_msg=f"{name} {field}")


# --------------------------------------------------------------------------- 7. episode metrics


def _hand_episodes(raw, learning, done, t, gamma):
    """Finished episodes in order (envs in index order within a step): the five fields of `episodes.FIELDS`."""
    n_steps, n_envs = raw.shape
    finished, running = [], [[0.0] * 5 for _ in range(n_envs)]
    for k in range(n_steps):
        for e in range(n_envs):
            discount = gamma ** int(t[k, e])  # t: the step at which the action was taken
            r, r_learning = raw[k, e], learning[k, e]
            for i, value in enumerate((r, discount * r, r_learning, discount * r_learning, 1.0)):
                running[e][i] += value
            if done[k, e]:
                finished.append(running[e])
                running[e] = [0.0] * 5
    return np.asarray(finished)


def _assert_summary(summary, finished, metric_window, episode_window):
    recent, selection = finished[-metric_window:].mean(axis=0), finished[-episode_window:].mean(axis=0)
    names = ("episode_return", "episode_discounted_return", "episode_return_learning",
             "episode_discounted_return_learning", "episode_length")  # fmt: skip
    for i, name in enumerate(names):
        np.testing.assert_allclose(float(summary[name]), recent[i], rtol=1e-5, atol=1e-5, err_msg=name)
    for i, name in enumerate(("selection_return", "selection_discounted_return")):
        np.testing.assert_allclose(float(summary[name]), selection[i], rtol=1e-5, atol=1e-5, err_msg=name)
    assert int(summary["episodes_completed"]) == len(finished)


def test_episode_stats_windows_on_a_hand_stream_longer_than_the_ring():
    defaults = {f.name: f.default for f in dataclasses.fields(dj.StaticConfig)}
    metric_window, episode_window = defaults["metric_window"], defaults["episode_window"]
    assert (metric_window, episode_window) == (10, 100)  # SPEC §5: curves over 10 episodes, selection over 100
    n_steps, gamma = 150, 0.9
    lengths = ([1, 2, 3], [2, 4, 1, 3])  # per env, cycled: episodes end together at some steps
    t = np.zeros((n_steps, 2), np.int32)
    done = np.zeros((n_steps, 2), np.float32)
    for e, cycle in enumerate(lengths):
        k, i = 0, 0
        while k < n_steps:
            for s in range(cycle[i % len(cycle)]):
                if k < n_steps:
                    t[k, e], done[k, e] = s, float(s == cycle[i % len(cycle)] - 1)
                    k += 1
            i += 1
    rng = np.random.default_rng(2)
    raw, learning = rng.normal(size=(2, n_steps, 2)).astype(np.float32)
    finished = _hand_episodes(f64(raw), f64(learning), done, t, gamma)
    assert len(finished) > episode_window + metric_window

    def body(stats, x):
        return stats.update(*x, jnp.asarray(gamma, jnp.float32)), None

    stream = tuple(jnp.asarray(x) for x in (raw, learning, done, t))
    stats, _ = jax.jit(lambda s: lax.scan(body, s, stream))(EpisodeStats.create(2, episode_window))
    _assert_summary(stats.summary(metric_window), finished, metric_window, episode_window)


def test_rollout_metrics_discount_the_original_reward_from_the_action_step(program, start, rollouts, trajectory):
    hp = ROLLOUT_HP["ppo"]
    gamma = float(hp.gamma)
    assert gamma != float(hp.gamma_critic)  # the metric's discount is the objective's
    rolled, batch, key_epochs = rollouts["ppo"]
    t, raw = trajectory["t"], trajectory["raw"]
    learning = np.where(t > FLIP_T0, -raw, raw)  # the flipped task's learning reward
    np.testing.assert_allclose(_by_step(batch.reward), learning, rtol=1e-6)  # the agent learns from r'
    assert np.any(learning != raw)
    _, metrics = program["learn"](start, rolled, batch, key_epochs, hp)
    finished = _hand_episodes(raw, learning, trajectory["done"], t, gamma)
    assert STATIC.metric_window < len(finished) < STATIC.episode_window  # the 10-episode window binds
    _assert_summary(metrics, finished, STATIC.metric_window, STATIC.episode_window)


# --------------------------------------------------------------------------- 8. AuxPPO


SMALL_ACTOR = _compiled(networks.Actor(2, (8, 8)))  # two action dimensions, a small trunk


def _actor_and_batch(seed=3, batch=8):
    """A small actor whose main and aux heads differ, observations and actions."""
    rng = np.random.default_rng(seed)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    obs = f32(rng.normal(size=(batch, 3)))
    params = SMALL_ACTOR.init(jax.random.PRNGKey(seed), obs[0])
    p = dict(params["params"])
    p["mean"] = {"kernel": f32(0.5 * rng.normal(size=(8, 2))), "bias": f32([0.1, -0.1])}
    p["aux_mean"] = {"kernel": f32(0.5 * rng.normal(size=(8, 2))), "bias": f32([-0.2, 0.3])}
    p["rho"], p["aux_rho"] = f32([0.2, -0.3]), f32([-0.1, 0.4])
    params = {**params, "params": p}
    action = f32(rng.normal(size=(batch, 2)))
    return params, obs, action, rng


def _actor_batch(obs, action, log_prob, advantage, t):
    n, f32 = obs.shape[0], lambda x: jnp.asarray(x, jnp.float32)
    return losses.Transitions(
        obs=obs, action=action, log_prob=f32(log_prob), reward=jnp.zeros(n), mask=jnp.ones(n), next_obs=obs,
        t=jnp.asarray(t, jnp.int32), mc_return=jnp.zeros(n), advantage=f32(advantage),
        extra_reward=jnp.zeros((n, 0)), extra_mask=jnp.zeros((n, 0)), extra_next_obs=jnp.zeros((n, 0, 3)),
    )  # fmt: skip


def test_aux_ppo_loss_has_both_ratios_against_pi_old_and_the_kl_of_the_main_head():
    params, obs, action, rng = _actor_and_batch()
    mean, std, aux_mean, aux_std = SMALL_ACTOR.apply(params, obs)
    lp_main, lp_aux = _gaussian_log_prob(action, mean, std), _gaussian_log_prob(action, aux_mean, aux_std)
    lp_old = lp_main + np.array([0.05, -0.1, 0.5, -0.5, 0.02, 0.1, -0.03, 0.3])  # pi_old is neither head; some clipped
    advantage = rng.normal(size=8)
    t = np.array([0, 1, 2, 3, 5, 8, 13, 40])
    gamma = 0.8
    hp = cfg.as_arrays(cfg.hparams("aux_ppo", gamma_actor=gamma))
    loss, kl = SMALL_ACTOR.actor_loss(params, _actor_batch(obs, action, lp_old, advantage, t), hp)
    w = gamma ** t.astype(np.float64)
    want = -np.mean(w * _surrogate(lp_main, lp_old, advantage) + (1 - w) * _surrogate(lp_aux, lp_old, advantage))
    np.testing.assert_allclose(float(loss), want, rtol=1e-5, err_msg="AuxPPO loss: both ratios against pi_old")
    np.testing.assert_allclose(float(kl), np.mean(lp_old - lp_main), rtol=1e-5, err_msg="approx KL of the main head")
    # The heads differ, so the aux ratio against pi_theta, or a KL of the aux head, would read otherwise.
    main_term = w * _surrogate(lp_main, lp_old, advantage)
    against_main = -np.mean(main_term + (1 - w) * _surrogate(lp_aux, lp_main, advantage))
    assert abs(against_main - want) > 1e-3 and abs(np.mean(lp_old - lp_aux) - np.mean(lp_old - lp_main)) > 1e-2


def test_kl_gate_of_update_step_reads_the_main_head_only(program, rollouts):
    rolled, batch, _ = rollouts["ppo"]
    hp = _hp("aux_ppo", gamma_actor=0.7)  # the default gate, 1.5 x 0.01
    params = rolled.actor_params  # synced by the rollout: the main head is pi_old, KL 0
    p = dict(params["params"])
    p["aux_mean"] = {**p["aux_mean"], "bias": p["aux_mean"]["bias"] + 2.0}  # the aux head far from pi_old
    carry = ({**params, "params": p}, rolled.critic_params, rolled.actor_opt, rolled.critic_opt)
    (actor, _, _, _), (_, _, kl, skipped) = program["update_step"](carry, _minibatch(batch), hp)
    assert abs(float(kl)) < 1e-5, f"approx KL {float(kl):.3g}: the main head is pi_old, only the aux head moved"
    assert float(skipped) == 0.0
    assert not np.allclose(actor["params"]["aux_mean"]["bias"], p["aux_mean"]["bias"])  # the actor stepped


@pytest.mark.parametrize("term", ["aux", "main"])
def test_aux_term_gradient_reaches_the_trunk_and_aux_head_never_the_main_head(term):
    params, obs, action, rng = _actor_and_batch()
    params = networks.sync_aux_head(params)
    mean, std, _, _ = SMALL_ACTOR.apply(params, obs)
    lp_old = _gaussian_log_prob(action, mean, std) + rng.uniform(-0.1, 0.1, 8)  # ratios inside the clip range
    # gamma_actor = 0: weights (1, 0) at t = 0 and (0, 1) at t >= 1, so one term is the whole loss.
    t = np.zeros(8) if term == "main" else np.arange(1, 9)
    batch = _actor_batch(obs, action, lp_old, rng.normal(size=8), t)
    hp = cfg.as_arrays(cfg.hparams("aux_ppo", gamma_actor=0.0))
    grads = SMALL_ACTOR.actor_grad(params, batch, hp)["params"]
    zero = ("mean", "rho") if term == "aux" else ("aux_mean", "aux_rho")
    for name, leaf in grads.items():
        norms = [float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(leaf)]
        if name in zero:
            assert max(norms) == 0.0, f"{term} term: gradient {max(norms):.3g} reaches {name}"
        else:
            assert min(norms) > 1e-6, f"{term} term: no gradient in {name}"


# --------------------------------------------------------------------------- 9. DisPPO and learning rates


def test_dis_ppo_batch_stores_the_step_of_s_t(program, rollouts, trajectory):
    rolled, batch, _ = rollouts["dis_ppo"]
    np.testing.assert_array_equal(_by_step(batch.t), trajectory["t"])  # S_t's step, not S_{t+1}'s
    # The time feature of S_t (last raw entry, t / 1000) says the same.
    np.testing.assert_allclose(trajectory["obs"][..., -1] * 1000.0, trajectory["t"], atol=1e-3)
    hp = ROLLOUT_HP["dis_ppo"]
    actor = program["actor"]
    mean, std, _, _ = actor.apply(rolled.actor_params, batch.obs)
    lp = _gaussian_log_prob(batch.action, mean, std)
    w = float(hp.gamma_actor) ** trajectory["t"].reshape(-1).astype(np.float64)
    loss, _ = actor.actor_loss(rolled.actor_params, batch, hp)
    np.testing.assert_allclose(float(loss), -np.mean(w * _surrogate(lp, f64(batch.log_prob), f64(batch.advantage))),
                               rtol=1e-5, atol=1e-7)  # fmt: skip


@jax.jit
def _adam_first_step(params, grads, lr):
    """One `optax.adam(lr)` step from a fresh state, as the trainer's optimizers take it."""
    tx = optax.adam(lr)
    updates, _ = tx.update(grads, tx.init(params), params)
    return optax.apply_updates(params, updates)


def test_critic_adam_step_uses_beta_times_the_actor_learning_rate(program, start):
    lr_actor, beta = 1e-3, 3.0
    hp = _hp("ppo", lr_actor=lr_actor, critic_lr_ratio=beta)
    np.testing.assert_allclose(float(hp.lr_critic), beta * lr_actor, rtol=1e-6)
    actor, critic = program["actor"], program["critic"]
    rng = np.random.default_rng(4)
    batch = _hand_batch(rng, batch=32, obs_size=start.obs.shape[-1], n_max=STATIC.n_max)
    mean, std, _, _ = actor.apply(start.actor_params, batch.obs)
    batch = batch.replace(log_prob=jnp.asarray(_gaussian_log_prob(batch.action, mean, std), jnp.float32))  # KL 0
    carry = (start.actor_params, start.critic_params, start.actor_opt, start.critic_opt)
    (new_actor, new_critic, _, _), (_, _, _, skipped) = program["update_step"](carry, batch, hp)
    assert float(skipped) == 0.0
    lr = lambda x: jnp.asarray(x, jnp.float32)
    critic_grads = critic.critic_grad(start.critic_params, batch, hp)
    want_critic = _adam_first_step(start.critic_params, critic_grads, lr(beta * lr_actor))
    want_actor = _adam_first_step(start.actor_params, actor.actor_grad(start.actor_params, batch, hp), lr(lr_actor))
    for got, want, what in ((new_critic, want_critic, "critic"), (new_actor, want_actor, "actor")):
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(f64(g), f64(w), rtol=1e-5, atol=1e-6, err_msg=f"{what}: Adam step")
    # Adam's first step moves each parameter by about lr: the critic's moved by about beta * lr_actor.
    moved = f64(new_critic["params"]["value"]["kernel"]) - f64(start.critic_params["params"]["value"]["kernel"])
    assert np.max(np.abs(moved)) > 2 * lr_actor
