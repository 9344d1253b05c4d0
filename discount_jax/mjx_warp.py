"""The old import path of `discount_jax.envs.mjx_warp`: the same module object, so that patching either patches both."""

import sys

from discount_jax.envs import mjx_warp as _module

sys.modules[__name__] = _module
