# Run here (2-core CPU, jax 0.10.2, brax 0.14.2) on 2026-12-13: .venv/bin/python benchmarks/results/brax-cpu-2026-12-13/run.py
import json, jax
from discount_jax import bench
cfg = bench.BraxConfig(num_envs=16, unroll_length=20, batch_size=16, num_minibatches=4, updates_per_batch=4)
b = bench.brax_ppo("halfcheetah", cfg, "mjx")
o0 = bench.ours_at_brax_config("halfcheetah", cfg, "mjx", 3, mjx_linesearch_chunk=0)
o8 = bench.ours_at_brax_config("halfcheetah", cfg, "mjx", 3)
print(json.dumps({"config": cfg.__dict__, "brax": b, "ours_mjx_loop": o0, "ours_default": o8, "hasattr_after": hasattr(jax, "device_put_replicated")}, indent=1))
