"""The old import path of `discount_jax.envs.linesearch`: the same module object, so that patching either patches both."""

import sys

from discount_jax.envs import linesearch as _module

sys.modules[__name__] = _module
