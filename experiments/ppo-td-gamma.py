"""Figure ppo-td-critic-ret: PPO-TD with gamma_C in {0.95, 0.97, 0.99, 0.995, 1}."""

from discount_jax.experiment import ALL_TASKS, Config, Experiment

EXPERIMENT = Experiment(
    name="ppo-td-gamma",
    title="PPO-TD, critic discount",
    tasks=ALL_TASKS,
    configs=tuple(Config.of(f"PPO-TD γC={g}", "ppo_td", gamma_critic=g) for g in (0.95, 0.97, 0.99, 0.995, 1.0)),
)
