"""Figure ppo-fhtd-vs-ppo-td-ret: PPO-FHTD, parameterisation 1 (heads 1..H), and H = 1024 as in param 2."""

from discount_jax.experiment import ALL_TASKS, Config, Experiment

EXPERIMENT = Experiment(
    name="fhtd-p1",
    title="PPO-FHTD, parameterisation 1",
    tasks=ALL_TASKS,
    configs=tuple(Config.of(f"H={h}", "ppo_fhtd", horizon=h, fhtd_param=1) for h in (16, 32, 64, 128, 256, 512))
    + (Config.of("H=1024", "ppo_fhtd", horizon=1024, fhtd_param=2),),
)
