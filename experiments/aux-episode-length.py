"""Figure aux-ppo-episode-len: as aux_ppo on ant, original and flipped; metric: episode length."""

from discount_jax.experiment import Experiment, discounted_configs

EXPERIMENT = Experiment(
    name="aux-episode-length",
    title="Episode length, discounted objective (ant)",
    tasks=("ant",),
    configs=discounted_configs(),
    metric="episode_length",
    selection="selection_discounted_return",
    flips=(False, True),
    tiny_tasks=("ant",),
    gpu_small_tasks=("ant",),
)
