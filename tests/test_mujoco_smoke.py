"""A short smoke run of every variant on halfcheetah (MJX), in one mixed program, plus the CLI."""

import json

import jax
import numpy as np
import pandas as pd
import pytest

import discount_jax as dj
from discount_jax import cli
from discount_jax import config as cfg
from variant_configs import hparams_of, row_configs


@pytest.mark.mujoco
def test_every_variant_runs_on_halfcheetah_in_one_program():
    # MJX's own line-search loop: its chunked version, the default, is the same physics (test_envs) and
    # takes half again as long to compile. It keeps the default start pool.
    static = dj.StaticConfig(
        task="halfcheetah", total_steps=64, rollout_length=32, num_minibatches=2, epochs=1, h_max=4, n_max=2,
        env=dj.EnvConfig(mjx_linesearch_chunk=0),
    )  # fmt: skip
    # Every row of the variant table; the rows whose actor reads gamma_actor run the flipped task, flipped at
    # flip_step(0.9) = 29, within the run's 64 steps.
    configs = row_configs(gamma_critic=0.99, gamma_actor=0.9, horizon=4, n_extra=2)
    configs["ppo_fhtd_2"]["horizon"] = 2  # parameterisation 2 reading a head below h_max
    grid = dj.stack_hparams([hparams_of(dict(c, flip_t0=dj.flip_step(0.9)) if "gamma_actor" in c else c)
                             for c in configs.values()])  # fmt: skip
    n = len(configs)
    dj.check_hparams(grid, static)
    train = jax.jit(jax.vmap(dj.make_train(static), (0, None)))
    state, metrics = jax.device_get(train(cfg.as_arrays(grid), jax.random.PRNGKey(0)))
    assert metrics["env_steps"].shape == (n, 2)
    np.testing.assert_array_equal(metrics["env_steps"][:, -1], 64)
    for key in ("critic_loss", "actor_loss", "approx_kl"):
        assert np.all(np.isfinite(metrics[key])), key
    assert not np.any(metrics["diverged"])
    assert np.all(np.isnan(metrics["episode_return"]))  # no 1000-step episode finished in 64 steps
    assert np.all(np.isfinite(state.obs)) and state.obs.shape == (n, 1, 18)


def test_train_command_writes_table_and_configuration(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--task", "probe", "--algorithm", "dis_ppo", "--gamma-actor", "0.9", "--seeds", "2",
            "--total-steps", "512", "--rollout-length", "256", "--num-minibatches", "8", "--epochs", "2",
            "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    frame = pd.read_csv(out / "results.csv")
    assert len(frame) == 4 and set(frame.seed) == {0, 1} and (frame.algorithm == "dis_ppo").all()
    config = json.loads((out / "config.json").read_text())
    assert config["static"]["rollout_length"] == 256 and config["versions"]["jax"] != "not installed"
    capsys.readouterr()
    assert cli.main(argv) == 2  # refuses to write over existing results, naming the flag train has
    error = capsys.readouterr().err
    assert "pass --force to overwrite it" in error and "--resume" not in error
    assert cli.main(argv[:-2] + ["--out", str(tmp_path / "bad"), "--algorithm", "trpo"]) == 2
    assert not (tmp_path / "bad").exists()  # refused before the output directory is made
