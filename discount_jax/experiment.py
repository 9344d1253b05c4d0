"""Experiments as data: one figure's tasks, configurations and metric, at three scales (SPEC §6).

An experiment file (see `experiments/`) defines `EXPERIMENT = Experiment(...)`;
`load_experiment(name_or_path)` finds it by name in `experiments/` or by path.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path
from typing import Any

from discount_jax import config as cfg
from discount_jax import envs

ALL_TASKS = envs.MUJOCO_TASKS
BASE_LR = 3e-4
# The paper's learning-rate search: alpha_A in {0.125, ..., 2} x 3e-4, beta in {1, 3}.
PAPER_LR_GRID = tuple((a * BASE_LR, b) for a in (0.125, 0.25, 0.5, 1.0, 2.0) for b in (1.0, 3.0))
PAPER_STEPS = 977 * 2048  # the first multiple of the rollout length >= 2e6
SELECTION_METRICS = ("selection_return", "selection_discounted_return")


@dataclasses.dataclass(frozen=True)
class Config:
    """One curve: a label, an algorithm and its hyper-parameters (`hparams` keywords).

    `flip_gamma` sets `flip_t0 = flip_step(flip_gamma)` on the flipped variant of a task.
    """

    label: str
    algorithm: str
    options: tuple[tuple[str, Any], ...] = ()
    flip_gamma: float | None = None

    @classmethod
    def of(cls, label: str, algorithm: str, *, flip_gamma: float | None = None, **options: Any) -> "Config":
        return cls(label, algorithm, tuple(sorted(options.items())), flip_gamma)

    def hparams(self, *, flip: bool, lr_actor: float, critic_lr_ratio: float) -> cfg.HParams:
        options = dict(self.options)
        if flip:
            if self.flip_gamma is None:
                raise ValueError(f"configuration {self.label!r} has no flip_gamma but runs on a flipped task")
            options["flip_t0"] = envs.flip_step(self.flip_gamma)
        return cfg.hparams(self.algorithm, lr_actor=lr_actor, critic_lr_ratio=critic_lr_ratio, **options)


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big a sweep is: steps, seeds, the learning-rate search and the trainer's loop sizes."""

    total_steps: int
    seeds: int
    search_seeds: int
    lr_grid: tuple[tuple[float, float], ...]
    rollout_length: int = 2048
    num_minibatches: int = 32
    epochs: int = 10
    num_envs: int = 1
    chunk_iterations: int = 10
    checkpoint_every: int = 1  # chunks
    mjx_solver: tuple[int, int] | None = None  # opt-in physics change (envs.make_env); None: Brax's
    mjx_linesearch_chunk: int | None = None  # same physics (envs.make_env); None: the default chunk, 0: MJX's loop
    mjx_impl: str = "jax"  # "warp": MuJoCo Warp, opt-in (envs.make_env); one device only in a sweep
    start_pool: int | None = None  # each env's next P starts drawn ahead, same values; None: 8 on MuJoCo (envs)

    def static_options(self) -> dict[str, Any]:
        return dict(
            total_steps=self.total_steps, rollout_length=self.rollout_length, num_minibatches=self.num_minibatches,
            epochs=self.epochs, num_envs=self.num_envs, mjx_solver=self.mjx_solver,
            mjx_linesearch_chunk=self.mjx_linesearch_chunk, mjx_impl=self.mjx_impl, start_pool=self.start_pool,
        )  # fmt: skip


SCALES = {
    # A 2-core CPU in minutes: one task, a two-point learning-rate search, 2 seeds.
    "tiny": Scale(
        total_steps=2048, seeds=2, search_seeds=1, lr_grid=((0.5 * BASE_LR, 3.0), (1.0 * BASE_LR, 3.0)),
        rollout_length=256, num_minibatches=4, epochs=2, chunk_iterations=4,
    ),
    # One GPU, about ten minutes per task at the paper's rollout and update sizes.
    "gpu-small": Scale(
        total_steps=16384, seeds=5, search_seeds=1, lr_grid=((0.5 * BASE_LR, 3.0), (1.0 * BASE_LR, 3.0)),
        chunk_iterations=2,
    ),
    # The paper: 2M steps, 30 seeds, the full search with 3 seeds per combination. 2M is not a multiple
    # of the 2048-step rollout; we run the 977 whole iterations that reach it (2,000,896 steps).
    "paper": Scale(total_steps=PAPER_STEPS, seeds=30, search_seeds=3, lr_grid=PAPER_LR_GRID, chunk_iterations=25),
}


def with_options(scale: Scale, *, envs_per_run: int = 1, mjx_solver: tuple[int, int] | None = None,
                 mjx_linesearch_chunk: int | None = None, mjx_impl: str | None = None,
                 start_pool: int | None = None) -> Scale:  # fmt: skip
    """`scale` with the opt-in protocol and physics changes (both off by default: the paper's setup),
    the line-search chunk (same values; None keeps the scale's), MJX's implementation (None keeps it) and
    the start pool (same values, a different env state: a sweep does not resume across it; None keeps it).

    `envs_per_run = E` runs E envs per run for `rollout_length / E` steps each: the same transitions per
    iteration, 1/E of the sequential env steps of a program.
    """
    if isinstance(envs_per_run, bool) or not isinstance(envs_per_run, int) or envs_per_run < 1:
        raise ValueError(f"envs_per_run must be an integer >= 1, got {envs_per_run!r}")
    if start_pool is not None:
        envs.check_start_pool(start_pool)
    if scale.rollout_length % envs_per_run:
        raise ValueError(f"envs_per_run = {envs_per_run} must divide the rollout length {scale.rollout_length}")
    return dataclasses.replace(
        scale, num_envs=scale.num_envs * envs_per_run, rollout_length=scale.rollout_length // envs_per_run,
        mjx_solver=tuple(mjx_solver) if mjx_solver is not None else scale.mjx_solver,  # hashable
        mjx_linesearch_chunk=mjx_linesearch_chunk if mjx_linesearch_chunk is not None else scale.mjx_linesearch_chunk,
        mjx_impl=mjx_impl if mjx_impl is not None else scale.mjx_impl,
        start_pool=start_pool if start_pool is not None else scale.start_pool,
    )  # fmt: skip


FINAL_SEED_OFFSET = 1000  # final-stage seeds are disjoint from the search's


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One figure: its tasks (with flipped variants), configurations, plotted and selection metrics."""

    name: str
    title: str
    tasks: tuple[str, ...]
    configs: tuple[Config, ...]
    metric: str = "episode_return"
    selection: str = "selection_return"
    flips: tuple[bool, ...] = (False,)
    tiny_tasks: tuple[str, ...] = ("halfcheetah",)
    gpu_small_tasks: tuple[str, ...] = ("halfcheetah",)

    def __post_init__(self) -> None:
        for task in self.tasks + self.tiny_tasks + self.gpu_small_tasks:
            if task not in envs.TASKS:
                raise ValueError(f"experiment {self.name!r}: unknown task {task!r}; allowed: {', '.join(envs.TASKS)}")
        if self.selection not in SELECTION_METRICS:
            raise ValueError(f"experiment {self.name!r}: selection must be one of {SELECTION_METRICS}")
        labels = [c.label for c in self.configs]
        if len(set(labels)) != len(labels) or not labels:
            raise ValueError(f"experiment {self.name!r}: configuration labels must be unique and non-empty: {labels}")
        for config in self.configs:  # validate every configuration now, not after compiling
            for flip in self.flips:
                config.hparams(flip=flip, lr_actor=BASE_LR, critic_lr_ratio=3.0)

    def tasks_at(self, scale: str) -> tuple[str, ...]:
        return {"tiny": self.tiny_tasks, "gpu-small": self.gpu_small_tasks}.get(scale, self.tasks)


def experiments_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "experiments"


def available_experiments() -> list[str]:
    return sorted(p.stem for p in experiments_dir().glob("*.py") if not p.name.startswith("_"))


def load_experiment(name_or_path: str) -> Experiment:
    """An experiment by name (a file `experiments/NAME.py`) or by the path of a `.py` file."""
    path = Path(name_or_path)
    if path.suffix != ".py":
        path = experiments_dir() / f"{name_or_path}.py"
    if not path.is_file():
        raise ValueError(f"unknown experiment {name_or_path!r}; available: {', '.join(available_experiments())}")
    spec = importlib.util.spec_from_file_location(f"discount_jax_experiment_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    experiment = getattr(module, "EXPERIMENT", None)
    if not isinstance(experiment, Experiment):
        raise ValueError(f"{path} must define EXPERIMENT = Experiment(...)")
    return experiment


def get_scale(name: str) -> Scale:
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; allowed: {', '.join(SCALES)}")
    return SCALES[name]


DISCOUNTED_GAMMAS = (0.9, 0.93, 0.95, 0.97, 0.99, 0.995)


def discounted_configs(gammas: tuple[float, ...] = DISCOUNTED_GAMMAS) -> tuple[Config, ...]:
    """Scenario 2 (objective discount gamma): PPO, DisPPO and AuxPPO for each gamma.

    `gamma_C = gamma` for all three; PPO weights the actor by 1, DisPPO and
    AuxPPO by `gamma^t`; a flipped task flips at `t0 = flip_step(gamma)`.
    """
    configs = []
    for g in gammas:
        common = dict(gamma_critic=g, gamma=g, flip_gamma=g)
        configs.append(Config.of(f"PPO γ={g}", "ppo", **common))
        configs.append(Config.of(f"DisPPO γ={g}", "dis_ppo", gamma_actor=g, **common))
        configs.append(Config.of(f"AuxPPO γ={g}", "aux_ppo", gamma_actor=g, **common))
    return tuple(configs)
