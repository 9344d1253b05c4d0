"""Figure ppo-td-mp-ret-1: PPO-TD-Ex with N in {0, 1, 2, 4} extra transitions, gamma_C = 1."""

from discount_jax.experiment import ALL_TASKS, Experiment, td_ex_configs

EXPERIMENT = Experiment(
    name="td-ex-1",
    title="PPO-TD-Ex, γC = 1",
    tasks=ALL_TASKS,
    configs=td_ex_configs(1.0),
)
