"""discount-jax: the PPO family of "A Deeper Look at Discounting Mismatch in Actor-Critic Algorithms" in JAX/MJX."""

from discount_jax.config import ALGORITHMS, HParams, StaticConfig, check_hparams, hparams, stack_hparams
from discount_jax.envs import TASKS, EnvConfig, EnvParams, EnvState, flip_step, make_env
from discount_jax.train import Trainer, TrainState, make_train, make_trainer
from discount_jax.api import run

__version__ = "0.1.0"

__all__ = [
    "ALGORITHMS", "TASKS", "EnvConfig", "EnvParams", "EnvState", "HParams", "StaticConfig", "TrainState", "Trainer",
    "check_hparams", "flip_step", "hparams", "make_env", "make_train", "make_trainer", "run", "stack_hparams",
]
