"""Figure ppo-ret: PPO with critic discounts gamma_C in {0.95, 0.97, 0.99, 0.995, 1} (scenario 1)."""

from discount_jax.experiment import ALL_TASKS, Config, Experiment

EXPERIMENT = Experiment(
    name="ppo-gamma",
    title="PPO, critic discount",
    tasks=ALL_TASKS,
    configs=tuple(Config.of(f"PPO γC={g}", "ppo", gamma_critic=g) for g in (0.95, 0.97, 0.99, 0.995, 1.0)),
)
