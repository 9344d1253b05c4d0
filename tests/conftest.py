"""Test configuration: strict rank promotion, float32 matmuls at full precision, on the CPU; the scripts of
`benchmarks/` (bench, learning_vs_brax, pool_ab) importable by name, as they import each other."""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# XLA's CPU backend without LLVM's optimisations, and its fusions emitted by the older elemental emitter rather
# than the MLIR fusion emitters: the suite's time is mostly compiling, which both shorten (BENCHMARKS.md, "Test
# suite"; the emitters halve the code generation of the probe's training programs), while its programs run a
# few steps each. Values differ from the default build at float rounding, as two differently fused programs may;
# under the elemental emitter a MuJoCo step's rounding can also depend on the program around it, so a test that
# compares two MuJoCo programs bit for bit compiles under the default emitters (test_envs, the line search). The
# sweeps the tests start as subprocesses inherit these settings (and the one below).
for flag in ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"):
    if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
# No Python traceback in each operation's location: lowering and compiling carry less (about a fifth less time
# for the MuJoCo programs); an XLA error then names no source line, a Python one still does.
os.environ.setdefault("JAX_TRACEBACK_IN_LOCATIONS_LIMIT", "0")
import jax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

jax.config.update("jax_numpy_rank_promotion", "raise")
# Results compared to float tolerance depend on it: full float32 matmuls.
jax.config.update("jax_default_matmul_precision", "float32")

# The files that take longest on the 2-core CPU, longest first (measured with `--durations`). `make test` hands
# each file to one of two workers in collection order (`--dist loadfile --no-loadscope-reorder`): starting
# with these keeps one worker from running a long MuJoCo file alone at the end.
LONGEST_FIRST = ("test_envs.py", "test_faults.py", "test_mujoco_smoke.py", "test_train.py", "test_sweep.py",
                 "test_bench.py", "test_clip.py", "test_report.py", "test_evaluate.py", "test_switches.py")  # fmt: skip


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, the file's order
