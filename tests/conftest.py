"""Test configuration: strict rank promotion, float32 matmuls at full precision, on the CPU; the scripts of
`benchmarks/` (bench, learning_vs_brax, pool_ab) importable by name, as they import each other."""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import jax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

jax.config.update("jax_numpy_rank_promotion", "raise")
# Results compared to float tolerance depend on it: full float32 matmuls.
jax.config.update("jax_default_matmul_precision", "float32")
