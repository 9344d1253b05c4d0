"""Experiments as data: one figure's tasks, configurations and metric, at three scales (SPEC §6).

An experiment file (see `experiments/`) defines `EXPERIMENT = Experiment(...)`;
`load_experiment(name_or_path)` finds it by name in `experiments/` or by path.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path
from typing import Any, Sequence

from discount_jax import config as cfg
from discount_jax import envs
from discount_jax.checks import check_int

ALL_TASKS = envs.MUJOCO_TASKS
BASE_LR = cfg.HPARAM_DEFAULTS["lr_actor"]  # the paper's alpha_A, which its search scales
# The paper's learning-rate search: alpha_A in {0.125, ..., 2} x 3e-4, beta in {1, 3}.
PAPER_LR_GRID = tuple((a * BASE_LR, b) for a in (0.125, 0.25, 0.5, 1.0, 2.0) for b in (1.0, 3.0))
PAPER_STEPS = cfg.PAPER_STEPS
PAPER_500K_STEPS = 245 * 2048  # the first multiple >= 5e5
SELECTION_METRICS = ("selection_return", "selection_discounted_return")


@dataclasses.dataclass(frozen=True)
class Config:
    """One curve: a label, an algorithm and its hyper-parameters (`hparams` keywords).

    `flip_gamma` sets the flip step of the flipped variant of a task, by `flip_rule` (one of
    `envs.FLIP_RULES`): "paper" `flip_step(flip_gamma)`, "reference" `reference_flip_step(flip_gamma)`.
    """

    label: str
    algorithm: str
    options: tuple[tuple[str, Any], ...] = ()
    flip_gamma: float | None = None
    flip_rule: str = "paper"

    def __post_init__(self) -> None:
        if self.flip_rule not in envs.FLIP_RULES:
            raise ValueError(f"configuration {self.label!r}: unknown flip_rule {self.flip_rule!r}; "
                             f"allowed: {', '.join(envs.FLIP_RULES)}")  # fmt: skip

    @classmethod
    def of(cls, label: str, algorithm: str, *, flip_gamma: float | None = None, flip_rule: str = "paper",
           **options: Any) -> "Config":  # fmt: skip
        return cls(label, algorithm, tuple(sorted(options.items())), flip_gamma, flip_rule)

    def hparams(self, *, flip: bool, lr_actor: float, critic_lr_ratio: float) -> cfg.HParams:
        options = dict(self.options)
        if flip:
            if self.flip_gamma is None:
                raise ValueError(f"configuration {self.label!r} has no flip_gamma but runs on a flipped task")
            options["flip_t0"] = envs.flip_step_by_rule(self.flip_gamma, self.flip_rule)
        return cfg.hparams(self.algorithm, lr_actor=lr_actor, critic_lr_ratio=critic_lr_ratio, **options)


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big a sweep is: steps, seeds, the learning-rate search and the trainer's loop sizes, and its env."""

    total_steps: int
    seeds: int
    search_seeds: int
    lr_grid: tuple[tuple[float, float], ...]
    rollout_length: int = cfg.SIZE_FIELDS["rollout_length"].default  # the trainer's loop sizes: `cfg.LOOP_SIZES`
    num_minibatches: int = cfg.SIZE_FIELDS["num_minibatches"].default
    epochs: int = cfg.SIZE_FIELDS["epochs"].default
    num_envs: int = cfg.SIZE_FIELDS["num_envs"].default
    chunk_iterations: int = 10
    checkpoint_every: int = 1  # chunks
    env: envs.EnvConfig = envs.EnvConfig()  # the paper's env unless an option says otherwise (envs.EnvConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.env, envs.EnvConfig):
            raise ValueError(f"env must be an envs.EnvConfig, got {self.env!r}")

    def static_options(self) -> dict[str, Any]:
        return dict(total_steps=self.total_steps, env=self.env, **{name: getattr(self, name) for name in cfg.LOOP_SIZES})

    def values(self) -> dict[str, Any]:
        """The fields by name, the env's flat among them (what a sweep's identity records)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "env"}
        return {**fields, **self.env.values()}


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
    # of the 2048-step rollout; we run the 977 whole iterations that reach it (`PAPER_STEPS`).
    "paper": Scale(total_steps=PAPER_STEPS, seeds=30, search_seeds=3, lr_grid=PAPER_LR_GRID, chunk_iterations=25),
    # The paper's protocol except 16 envs per run (128 steps each per iteration): the same 2,048 transitions
    # per iteration and 977 iterations, 1/16 of the sequential env steps. NOT the paper's one-env protocol.
    "fast": Scale(total_steps=PAPER_STEPS, seeds=30, search_seeds=3, lr_grid=PAPER_LR_GRID, chunk_iterations=25,
                  num_envs=16, rollout_length=128, checkpoint_every=25),
    # The paper's one-env protocol (one env per run, 2,048-step rollouts) at a quarter of its step budget: 245
    # iterations, 501,760 steps.  Its MC critic is the paper's, so it is the scale of the claims `fast` cannot
    # test (SPEC §6); a stage spans several GPU calls, checkpointed every 5 iterations.
    "paper-500k": Scale(total_steps=PAPER_500K_STEPS, seeds=30, search_seeds=3, lr_grid=PAPER_LR_GRID,
                        chunk_iterations=5),
}


def _small(name: str) -> str:
    """A small scale's size, as its results are labelled: '2,048 steps, a 2-pair search, 2 seeds'."""
    s = SCALES[name]
    return f"{s.total_steps:,} steps, a {len(s.lr_grid)}-pair search, {s.seeds} seeds"


# Scales whose protocol is not the paper's (a result at one of them is labelled so).
NOT_PAPER_PROTOCOL = {"tiny": f"{_small('tiny')}: a smoke test, not a result", "gpu-small": _small("gpu-small"),
                      "fast": f"{SCALES['fast'].num_envs} envs per run (the paper runs one)",
                      "paper-500k": f"the paper's one-env protocol at {PAPER_500K_STEPS:,} steps per run (the paper: "
                                    f"{PAPER_STEPS:,})"}  # fmt: skip


def with_options(scale: Scale, *, envs_per_run: int = 1, env: envs.EnvConfig | None = None,
                 **env_options: Any) -> Scale:  # fmt: skip
    """`scale` with E envs per run, its env replaced by `env` if given, then the env options given
    (`envs.EnvConfig` fields; None keeps the env's).

    The env's defaults are the paper's setup; the opt-in protocol and physics changes (`mjx_solver`,
    `clip_actions=False`) make other runs, and the start pool the same values in a different env state (a
    sweep does not resume across it).  `envs_per_run = E` runs E envs per run for `rollout_length / E`
    steps each: the same transitions per iteration, 1/E of the sequential env steps of a program.
    """
    check_int("envs_per_run", envs_per_run, minimum=1)
    unknown = sorted(set(env_options) - set(envs.ENV_FIELDS))
    if unknown:
        raise ValueError(f"unknown env option {unknown[0]!r}; allowed: {', '.join(envs.ENV_FIELDS)}")
    if env is not None and not isinstance(env, envs.EnvConfig):
        raise ValueError(f"env must be an envs.EnvConfig, got {env!r}")
    env = (env or scale.env).replace(**{k: v for k, v in env_options.items() if v is not None})
    if scale.rollout_length % envs_per_run:
        raise ValueError(f"envs_per_run = {envs_per_run} must divide the rollout length {scale.rollout_length}")
    return dataclasses.replace(
        scale, num_envs=scale.num_envs * envs_per_run, rollout_length=scale.rollout_length // envs_per_run, env=env
    )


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
    in_paper: bool = True  # a figure of the paper; False: beyond it (the reference's switches)
    subset: tuple[str, ...] = ()  # the labels kept by `on_configs`: this is a part of the figure's configurations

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

    def on_tasks(self, tasks: tuple[str, ...], scale: str) -> "Experiment":
        """This experiment restricted to those of `tasks` it runs at `scale` (at every scale); None if none."""
        kept = tuple(t for t in self.tasks_at(scale) if t in tasks)
        if not kept:
            return None
        return dataclasses.replace(self, tasks=kept, tiny_tasks=kept, gpu_small_tasks=kept)

    def on_configs(self, wanted: Sequence[str]) -> "Experiment":
        """This experiment with only the configurations `wanted` (labels, or positions in `configs` as "0", "1",
        ...), in its own order: a part of its grid, run as a sweep of its own.  Each configuration chooses its
        learning rates from its own search runs, so a part's results are those of the whole figure's sweep."""
        labels = [c.label for c in self.configs]
        chosen = set()
        for item in wanted:
            item = item.strip()
            if item in labels:
                chosen.add(item)
            elif item.isdigit() and int(item) < len(labels):
                chosen.add(labels[int(item)])
            else:
                raise ValueError(f"experiment {self.name!r} has no configuration {item!r}; its configurations: "
                                 f"{', '.join(f'{i}: {label}' for i, label in enumerate(labels))}")  # fmt: skip
        kept = tuple(c for c in self.configs if c.label in chosen)
        if not kept:
            raise ValueError(f"experiment {self.name!r}: no configuration chosen from {list(wanted)}")
        subset = tuple(c.label for c in kept) if len(kept) < len(self.configs) or self.subset else ()
        return dataclasses.replace(self, configs=kept, subset=subset)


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


def paper_experiments() -> list[str]:
    """The experiments that are figures of the paper (`Experiment.in_paper`)."""
    return [n for n in available_experiments() if load_experiment(n).in_paper]


def get_scale(name: str) -> Scale:
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; allowed: {', '.join(SCALES)}")
    return SCALES[name]


DISCOUNTED_GAMMAS = (0.9, 0.93, 0.95, 0.97, 0.99, 0.995)


def discounted_configs(gammas: tuple[float, ...] = DISCOUNTED_GAMMAS, flip_rule: str = "paper") -> tuple[Config, ...]:
    """Scenario 2 (objective discount gamma): PPO, DisPPO and AuxPPO for each gamma.

    `gamma_C = gamma` for all three; PPO weights the actor by 1, DisPPO and
    AuxPPO by `gamma^t`; a flipped task flips at `t0 = flip_step(gamma)`, or
    at the reference's step with `flip_rule="reference"`.
    """
    configs = []
    for g in gammas:
        common = dict(gamma_critic=g, gamma=g, flip_gamma=g, flip_rule=flip_rule)
        configs.append(Config.of(f"PPO γ={g}", "ppo", **common))
        configs.append(Config.of(f"DisPPO γ={g}", "dis_ppo", gamma_actor=g, **common))
        configs.append(Config.of(f"AuxPPO γ={g}", "aux_ppo", gamma_actor=g, **common))
    return tuple(configs)


TD_EX_EXTRA = (0, 1, 2, 4)


def td_ex_configs(gamma_critic: float, td_ex_branch: str = "paper") -> tuple[Config, ...]:
    """PPO-TD-Ex with N in {0, 1, 2, 4} extra transitions at `gamma_critic`, successors by `td_ex_branch`.

    N = 0 has no successors, so its run is the same in both modes: it keeps the paper's mode (and so is
    the same run as the paper-mode figure's, shared when both run in one sweep).
    """
    configs = []
    for n in TD_EX_EXTRA:
        branch = td_ex_branch if n else "paper"
        label = f"N={n}" if td_ex_branch == "paper" or not n else f"N={n} ({td_ex_branch})"
        configs.append(Config.of(label, "ppo_td_ex", gamma_critic=gamma_critic, n_extra=n, td_ex_branch=branch))
    return tuple(configs)


def weighting_configs(gammas: tuple[float, ...] = DISCOUNTED_GAMMAS) -> tuple[Config, ...]:
    """Scenario 2 with every actor weighting of `config.ACTOR_WEIGHTINGS`, for each gamma.

    PPO (weight 1) and DisPPO (`gamma^t`) as in `discounted_configs`, and DisPPO with the reference's
    unpublished weightings `1 - gamma^(t+1)`, `1/(t+1)` and `log(t+1)`; `gamma_C = gamma_A = gamma`.
    """
    names = {"complement": "1-γ^(t+1)", "inverse_linear": "1/(t+1)", "log_linear": "log(t+1)"}
    configs = []
    for g in gammas:
        common = dict(gamma_critic=g, gamma=g, flip_gamma=g)
        configs.append(Config.of(f"PPO γ={g}", "ppo", **common))
        configs.append(Config.of(f"DisPPO γ={g}", "dis_ppo", gamma_actor=g, **common))
        for weighting, name in names.items():
            configs.append(Config.of(f"DisPPO {name} γ={g}", "dis_ppo", gamma_actor=g, actor_weighting=weighting,
                                     **common))  # fmt: skip
    return tuple(configs)
