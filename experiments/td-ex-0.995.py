"""Figure ppo-td-mp-ret-0.995: PPO-TD-Ex with N in {0, 1, 2, 4} extra transitions, gamma_C = 0.995."""

from discount_jax.experiment import ALL_TASKS, Experiment, td_ex_configs

EXPERIMENT = Experiment(
    name="td-ex-0.995",
    title="PPO-TD-Ex, γC = 0.995",
    tasks=ALL_TASKS,
    configs=td_ex_configs(0.995),
)
