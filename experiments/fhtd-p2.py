"""Figure ppo-active-fhtd-ret: PPO-FHTD, parameterisation 2 (all 1024 heads trained, head H read)."""

from discount_jax.experiment import ALL_TASKS, Config, Experiment

EXPERIMENT = Experiment(
    name="fhtd-p2",
    title="PPO-FHTD, parameterisation 2",
    tasks=ALL_TASKS,
    configs=tuple(
        Config.of(f"H={h}", "ppo_fhtd", horizon=h, fhtd_param=2) for h in (16, 32, 64, 128, 256, 512, 1024)
    ),
)
