"""Beyond the paper: PPO, DisPPO and the reference's unpublished actor weightings, discounted objective.

The reference's DisPPO agent also weights the actor by 1 - gamma^(t+1), 1/(t+1) and log(t+1) (its
`d_scheme`); the paper reports none of them.  The setting is the aux figure's: ant and halfcheetah,
original and flipped, gamma in {0.9, ..., 0.995}, the discounted return of the original reward.
"""

from discount_jax.experiment import Experiment, weighting_configs

EXPERIMENT = Experiment(
    name="actor-weightings",
    title="Actor weightings, discounted objective",
    tasks=("ant", "halfcheetah"),
    in_paper=False,
    configs=weighting_configs(),
    metric="episode_discounted_return",
    selection="selection_discounted_return",
    flips=(False, True),
)
