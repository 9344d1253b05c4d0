"""discount-jax: the PPO family of "A Deeper Look at Discounting Mismatch in Actor-Critic Algorithms" in JAX/MJX."""

import os as _os

# XLA's CPU concurrency-optimised scheduler deadlocks on some of our vmapped
# training programs (seen with jax 0.10.2 on a 2-core CPU: all threads idle in
# block_until_ready, reproducibly for some grid sizes). The flag only affects
# the CPU backend and must be set before JAX initialises it.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

from discount_jax.config import ALGORITHMS, HParams, StaticConfig, check_hparams, hparams, stack_hparams
from discount_jax.envs import TASKS, EnvState, flip_step, make_env
from discount_jax.train import Trainer, TrainState, make_train, make_trainer
from discount_jax.api import run

__version__ = "0.1.0"

__all__ = [
    "ALGORITHMS", "TASKS", "EnvState", "HParams", "StaticConfig", "TrainState", "Trainer",
    "check_hparams", "flip_step", "hparams", "make_env", "make_train", "make_trainer", "run", "stack_hparams",
]
