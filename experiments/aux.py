"""Figure aux_ppo: PPO, DisPPO, AuxPPO on ant and halfcheetah, original and flipped; discounted return."""

from discount_jax.experiment import Experiment, discounted_configs

EXPERIMENT = Experiment(
    name="aux",
    title="PPO, DisPPO and AuxPPO, discounted objective",
    tasks=("ant", "halfcheetah"),
    configs=discounted_configs(),
    metric="episode_discounted_return",
    selection="selection_discounted_return",
    flips=(False, True),
)
