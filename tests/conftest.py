"""Test configuration: strict rank promotion, float32 matmuls at full precision, on the CPU."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
# Results compared to float tolerance depend on it: full float32 matmuls.
jax.config.update("jax_default_matmul_precision", "float32")
