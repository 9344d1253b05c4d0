"""Figure aux_ppo's flipped tasks with the reference code's flip step: r kept while t < int(log 0.05 / log γ).

Two steps before the paper's t0 = min{t : γ^t < 0.05} at every γ; set beside aux's flipped panels to see whether
the choice moves claim 10.
"""

from discount_jax.experiment import Experiment, discounted_configs

EXPERIMENT = Experiment(
    name="aux-reference-flip",
    title="PPO, DisPPO and AuxPPO on the flipped tasks, the reference's flip step",
    tasks=("ant", "halfcheetah"),
    configs=discounted_configs(flip_rule="reference"),
    metric="episode_discounted_return",
    selection="selection_discounted_return",
    flips=(True,),
    in_paper=False,
)
