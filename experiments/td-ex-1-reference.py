"""Figure ppo-td-mp-ret-1 with the reference code's successors: from the state after the main step, t = 0.

Claim 5's drop at gamma_C = 1 may come from where the reference branches; this is that mode, to set beside
td-ex-1 (the paper's: successors of S_t with the same t).
"""

from discount_jax.experiment import ALL_TASKS, Experiment, td_ex_configs

EXPERIMENT = Experiment(
    name="td-ex-1-reference",
    title="PPO-TD-Ex, γC = 1, the reference's successors",
    tasks=ALL_TASKS,
    in_paper=False,
    configs=td_ex_configs(1.0, td_ex_branch="reference"),
)
