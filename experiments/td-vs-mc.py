"""Figure ppo-td-mc-ret: PPO (MC critic target) against PPO-TD (TD(0) target), both gamma_C = 1."""

from discount_jax.experiment import ALL_TASKS, Config, Experiment

EXPERIMENT = Experiment(
    name="td-vs-mc",
    title="PPO (MC) vs PPO-TD, γC = 1",
    tasks=ALL_TASKS,
    configs=(Config.of("PPO γC=1", "ppo", gamma_critic=1.0), Config.of("PPO-TD γC=1", "ppo_td", gamma_critic=1.0)),
)
