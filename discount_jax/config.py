"""Static configuration (shapes and loop lengths) and the traced hyper-parameters.

Everything the paper varies is a field of `HParams`, a pytree of arrays, so a
grid of configurations is one `vmap` axis.  `StaticConfig` holds only what sets
shapes or loop lengths; two programs with equal `StaticConfig` share one
compilation.  Validation happens here, on concrete values, before anything is
traced or compiled.

Each hyper-parameter a user gives is declared once, as a `Knob` of `KNOBS` (default, type, bound or
allowed names, help), and each size of `StaticConfig` as a field with its help and bound (`SIZE_FIELDS`):
`hparams`' keywords and checks, `dj.run`'s keywords, the command's flags and the report's defaults are
made from them.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from discount_jax import envs, variants
from discount_jax.checks import check_int, is_int, readable
from discount_jax.variants import (  # noqa: F401 - the variant table's names, re-exported
    ACTOR_WEIGHTINGS, ALGORITHMS, CRITIC_TARGETS, FHTD_TARGET, VARIANTS, Variant,
)  # fmt: skip

# Where PPO-TD-Ex's successors start [choice]: "paper" from S_t with the same t; "reference" from the
# state after the main step (S_{t+1}, or the next episode's start) with t = 0, as the reference's oracle.
TD_EX_BRANCHES = ("paper", "reference")
PAPER_BRANCH, REFERENCE_BRANCH = range(len(TD_EX_BRANCHES))
PAPER_STEPS = 977 * 2048  # the paper's 2e6 steps as whole iterations: the first multiple of the rollout >= 2e6


def _size(default: Any, help: str, *, kind: type = int, minimum: int = 1, derived: bool = False) -> Any:
    """A field of `StaticConfig` declared once: its default, type, bound and help (the CLI's flag and its text).

    `derived`: the Python API sizes it from the run's hyper-parameters unless told otherwise (`h_max` from the
    FHTD horizon, ...), so the command line has no flag for it.
    """
    return dataclasses.field(default=default, metadata=dict(help=help, kind=kind, minimum=minimum, derived=derived))


@dataclasses.dataclass(frozen=True)
class StaticConfig:
    """Shapes and loop lengths of one compiled program (hashable), and the env it steps (`env`, one
    `envs.EnvConfig`: `StaticConfig(task="probe", env=EnvConfig(start_pool=0))`, `static.env.start_pool`).

    `h_max` is the number of FHTD heads (0: the program has no FHTD run) and
    `n_max` the number of branch successors per step (0: no PPO-TD-Ex run).
    The reward flip is no shape: each run's `t0` is a hyper-parameter (`envs.NO_FLIP`: no flip).

    On MuJoCo Warp the env must be sized for the worlds one step of the program runs at once, which
    follow from the program's shapes: `warp_runs` (the runs it vmaps over) x `num_envs` x TD-Ex's
    successors.  So `env.warp_worlds` stays None here and `env_config` fills it in; a config that set it
    could disagree with the shapes (and a `dataclasses.replace` of `warp_runs` would not update it).
    """

    task: str = "halfcheetah"
    total_steps: int = PAPER_STEPS
    rollout_length: int = _size(2048, "env steps per env per iteration (the rollout)")
    num_envs: int = _size(1, "envs per run, stepped in parallel: rollout_length x num_envs transitions per iteration")
    epochs: int = _size(10, "passes over each iteration's batch")
    num_minibatches: int = _size(32, "minibatches per epoch (they must divide rollout_length x num_envs)")
    hidden_sizes: tuple[int, ...] = _size((64, 64), "the actor's and critic's hidden layer widths", kind=tuple)
    h_max: int = _size(0, "FHTD heads of the program (0: no PPO-FHTD run)", minimum=0, derived=True)
    n_max: int = _size(0, "TD-Ex successors per step of the program (0: no PPO-TD-Ex run)", minimum=0, derived=True)
    episode_window: int = _size(100, "the last completed episodes that episode_return averages")
    metric_window: int = _size(10, "the last completed episodes that the learning curves average")
    warp_runs: int = _size(1, "on warp: the runs the program vmaps over (sizes its shared contact buffer)", derived=True)
    env: envs.EnvConfig = envs.EnvConfig()

    def __post_init__(self) -> None:
        if self.task not in envs.TASKS:
            raise ValueError(f"unknown task {self.task!r}; allowed: {', '.join(envs.TASKS)}")
        if not isinstance(self.env, envs.EnvConfig):
            raise ValueError(f"env must be an envs.EnvConfig, got {self.env!r}")
        self.env.check_task(self.task)
        if self.env.warp_worlds is not None:
            raise ValueError(f"env.warp_worlds={self.env.warp_worlds!r}: a StaticConfig sizes warp itself, from "
                             "warp_runs x num_envs x n_max; leave it None and set warp_runs")  # fmt: skip
        for name in ("rollout_length", "num_envs", "epochs", "num_minibatches", "metric_window", "h_max", "n_max"):
            check_int(name, getattr(self, name), minimum=SIZE_FIELDS[name].metadata["minimum"])
        check_int("episode_window", self.episode_window, minimum=self.metric_window)
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"rollout_length * num_envs = {self.batch_size} must be a multiple of "
                f"num_minibatches = {self.num_minibatches}"
            )
        check_int("total_steps", self.total_steps, minimum=1)
        if self.total_steps % self.batch_size:
            raise ValueError(
                f"total_steps = {self.total_steps} must be a multiple of the steps per iteration "
                f"(rollout_length * num_envs = {self.batch_size})"
            )
        check_int("warp_runs", self.warp_runs, minimum=1)
        if not self.hidden_sizes or any(not is_int(h, 1) for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be a non-empty tuple of positive integers, got {self.hidden_sizes!r}")

    @property
    def batch_size(self) -> int:
        """Transitions per iteration (branch successors not counted)."""
        return self.rollout_length * self.num_envs

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_iterations(self) -> int:
        return self.total_steps // self.batch_size

    @property
    def warp_worlds(self) -> int | None:
        """On warp, the worlds one step of the program runs at once: runs x envs x TD-Ex successors."""
        if self.env.mjx_impl != "warp":
            return None
        return self.warp_runs * self.num_envs * max(1, self.n_max)

    @property
    def env_config(self) -> envs.EnvConfig:
        """The env config the program builds its env from: `env`, sized for `warp_worlds` on warp."""
        return self.env if self.warp_worlds is None else self.env.replace(warp_worlds=self.warp_worlds)

    def make_env(self) -> envs.Env:
        return envs.make_env(self.task, self.env_config)

    def values(self) -> dict[str, Any]:
        """The fields by name, the env's flat among them (sized: `warp_worlds` as the program runs it)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "env"}
        return {**fields, **self.env_config.values()}


STATIC_FIELDS = tuple(f.name for f in dataclasses.fields(StaticConfig) if f.name != "env")
# The declared sizes (`_size`): their metadata makes the checks above and the command's flags.
SIZE_FIELDS = {f.name: f for f in dataclasses.fields(StaticConfig) if "help" in f.metadata}
LOOP_SIZES = ("rollout_length", "num_minibatches", "epochs", "num_envs")  # what an experiment's scale sets


# What a bound of `Knob` allows, as a check of a whole grid and the words a refusal says.
BOUNDS = {
    "unit": (lambda v: np.isfinite(v) & (v >= 0) & (v <= 1), "a number in [0, 1]"),
    "positive": (lambda v: np.isfinite(v) & (v > 0), "a number > 0"),
    "1 or 2": (lambda v: (v == 1) | (v == 2), "1 or 2"),
    ">= 1": (lambda v: v >= 1, "an integer >= 1"),
    ">= 0": (lambda v: v >= 0, "an integer >= 0"),
}


@dataclasses.dataclass(frozen=True)
class Knob:
    """One hyper-parameter as a user gives it: `hparams`' keyword, `dj.run`'s and the command's flag.

    `kind` is what the user gives (float, int, or str for a name of `choices`, which the run holds as the
    name's index); `bound` a key of `BOUNDS` (`check_hparams` applies it to every run); `none`, where the
    default is None, what None means; `searched`: a sweep searches it (the learning rates), so it does not
    tell one configuration from another (the report's configuration columns are the others).  `name` is its
    field's.
    """

    default: Any
    kind: type
    help: str
    bound: str | None = None
    choices: tuple[str, ...] = ()
    none: str = ""
    searched: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        if self.bound is not None and self.bound not in BOUNDS:
            raise ValueError(f"unknown bound {self.bound!r}; allowed: {', '.join(BOUNDS)}")

    @property
    def allowed(self) -> str:
        """What a value may be, in a refusal's words."""
        text = BOUNDS[self.bound][1] if self.bound else f"one of {', '.join(self.choices)}"
        return f"{text} (or None for {self.none})" if self.none and self.kind is int else text

    @property
    def help_text(self) -> str:
        """The flag's help: what it is and its default."""
        default = self.none if self.default is None else self.default
        return f"{self.help} (default: {default})"


def knob(default: Any, kind: type, help: str, bound: str | None = None, **options: Any) -> Any:
    """A field of `HParams` that a user gives, declared once (`Knob`): rejax's `struct.field` with metadata."""
    return struct.field(metadata={"knob": Knob(default, kind, help, bound, **options)})


@struct.dataclass
class HParams:
    """Traced hyper-parameters of one run (or, stacked, of a grid of runs).

    A field declared with `knob` is a hyper-parameter a user gives (`KNOBS`): a new one is one line here
    and its use.  `gamma_actor` weights the actor terms by `gamma_actor**t` (DisPPO: the whole loss;
    AuxPPO: `gamma**t` on the main head, `1 - gamma**t` on the aux head); `gamma` is the objective's
    discount, used for the discounted-return metric.  `horizon` and `fhtd_param` matter only for
    PPO-FHTD, `n_extra` and `td_ex_branch` (an index of `TD_EX_BRANCHES`) only for PPO-TD-Ex.
    `actor_weighting` (an index of `ACTOR_WEIGHTINGS`) is the main actor term's weight.  `flip_t0` is the
    reward flip step (`envs.NO_FLIP`: none).

    `algorithm` (an index of `ALGORITHMS`) names the run's row of `VARIANTS`, for reports; `critic_target`
    (an index of `CRITIC_TARGETS`), `aux_head` (1: the aux term joins the actor loss) and
    `advantage_discount` (the `gamma` of the actor's `delta_t(gamma)`) are that row (`variants.traced_fields`):
    the core reads them, never `algorithm`.  The fields' order is the results table's column order.
    """

    algorithm: jax.Array
    gamma_actor: jax.Array = knob(1.0, float, "gamma_A: the actor terms' weight gamma_A^t", "unit")
    gamma_critic: jax.Array = knob(None, float, "gamma_C: the critic's discount", "unit",
                                   none="the algorithm's: 0.99, 1 for ppo_fhtd")  # fmt: skip
    gamma: jax.Array = knob(None, float, "the objective's discount, of the discounted-return metric", "unit",
                            none="gamma_critic")  # fmt: skip
    horizon: jax.Array = knob(1, int, "H: PPO-FHTD's horizon, the head it reads", ">= 1")
    fhtd_param: jax.Array = knob(1, int, "PPO-FHTD's parameterisation: 1 trains heads 1..H, 2 every head", "1 or 2")
    n_extra: jax.Array = knob(0, int, "N: PPO-TD-Ex's extra transitions per step", ">= 0")
    lr_actor: jax.Array = knob(3e-4, float, "alpha_A: the actor's learning rate", "positive", searched=True)
    critic_lr_ratio: jax.Array = knob(3.0, float, "beta: the critic's learning rate over the actor's", "positive",
                                      searched=True)  # fmt: skip
    flip_t0: jax.Array = knob(None, int, "the reward flip's step t0 (envs.flip_step(gamma) is the paper's)", ">= 0",
                              none="no flip")  # fmt: skip
    gae_lambda: jax.Array = knob(0.0, float, "GAE's lambda of the actor's advantage (0: the one-step TD error)",
                                 "unit")  # fmt: skip
    kl_threshold: jax.Array = knob(1.5 * 0.01, float, "the KL gate: an actor step is skipped above this approximate "
                                   "KL (the reference's 1.5 x 0.01; the paper says 0.01)", "positive")  # fmt: skip
    clip_epsilon: jax.Array = knob(0.2, float, "PPO's clipping range epsilon", "positive")
    actor_weighting: jax.Array = knob(None, str, "the main actor term's per-sample weight (dis_ppo may take any)",
                                      choices=ACTOR_WEIGHTINGS,
                                      none="the algorithm's: discount for dis_ppo and aux_ppo, none otherwise")  # fmt: skip
    td_ex_branch: jax.Array = knob("paper", str, "where ppo_td_ex's successors start: paper (S_t, the same t) or "
                                   "reference (the state after the main step, t = 0)", choices=TD_EX_BRANCHES)  # fmt: skip
    critic_target: jax.Array
    aux_head: jax.Array
    advantage_discount: jax.Array

    @property
    def lr_critic(self) -> jax.Array:
        return self.lr_actor * self.critic_lr_ratio


# The hyper-parameters a user gives (`hparams`' keywords, `dj.run`'s besides the static options, the flags).
KNOBS = tuple(dataclasses.replace(f.metadata["knob"], name=f.name) for f in dataclasses.fields(HParams)
              if "knob" in f.metadata)  # fmt: skip
HPARAM_KNOBS = {k.name: k for k in KNOBS}
HPARAM_KWARGS = tuple(HPARAM_KNOBS)
HPARAM_DEFAULTS = {k.name: k.default for k in KNOBS}
SEARCHED = tuple(k.name for k in KNOBS if k.searched)  # the learning rates: a sweep's stage plan sets them per run
HPARAM_FIELDS = tuple(f.name for f in dataclasses.fields(HParams))
# What the algorithm's name says in a results table: its row's critic target and aux head.
ROW_ONLY_FIELDS = ("critic_target", "aux_head")
INT_FIELDS = ("algorithm", *(k.name for k in KNOBS if k.kind is not float), *ROW_ONLY_FIELDS)
NAMED_FIELDS = {"algorithm": ALGORITHMS, **{k.name: k.choices for k in KNOBS if k.choices}}


def hparams(algorithm: str = "ppo", **given: Any) -> HParams:
    """One run's hyper-parameters from readable values: `given` are `KNOBS` by name, each defaulting to its own.

    The algorithm's row of `VARIANTS` sets the traced fields the core reads (`variants.traced_fields`), and
    the defaults that depend on it: `gamma_critic` 0.99, and 1 for PPO-FHTD, whose heads bootstrap without
    discount (it must be 1 there); `actor_weighting` "discount" for DisPPO and AuxPPO, "none" otherwise
    (DisPPO may take any of `ACTOR_WEIGHTINGS`).  `gamma` (the objective's discount, for the
    discounted-return metric) defaults to `gamma_critic`; `flip_t0=None` is no flip (`envs.flip_step(gamma)`
    gives the paper's `t0`).
    """
    unknown = sorted(set(given) - set(HPARAM_KNOBS))
    if unknown:
        raise ValueError(f"unknown hyper-parameter {unknown[0]!r}; allowed: {', '.join(HPARAM_KNOBS)}")
    row = variants.variant(algorithm)
    values = {**HPARAM_DEFAULTS, **given}
    if values["gamma_critic"] is None:
        values["gamma_critic"] = variants.default_gamma_critic(row)
    if values["gamma"] is None:
        values["gamma"] = values["gamma_critic"]
    if values["actor_weighting"] is None:
        values["actor_weighting"] = row.actor_weighting
    values["flip_t0"] = envs.resolve_flip_t0(values["flip_t0"])
    for name, allowed in NAMED_FIELDS.items():
        if name in values:
            if values[name] not in allowed:
                raise ValueError(f"unknown {name} {values[name]!r}; allowed: {', '.join(allowed)}")
            values[name] = allowed.index(values[name])
    values.update(algorithm=ALGORITHMS.index(algorithm), **variants.traced_fields(row, values["gamma_critic"]))
    hp = HParams(**{k: np.asarray(values[k], np.int32 if k in INT_FIELDS else np.float32) for k in HPARAM_FIELDS})
    check_hparams(hp)
    return hp


# `hparams`' signature as the declaration makes it: `help(dj.hparams)` and editors show every keyword and default.
hparams.__signature__ = inspect.Signature([
    inspect.Parameter("algorithm", inspect.Parameter.POSITIONAL_OR_KEYWORD, default="ppo", annotation=str),
    *(inspect.Parameter(k.name, inspect.Parameter.KEYWORD_ONLY, default=k.default,
                        annotation=k.kind if k.default is not None else f"{k.kind.__name__} | None") for k in KNOBS),
], return_annotation=HParams)  # fmt: skip


def default_gamma_critic(algorithm: str) -> float:
    """The critic's discount an algorithm has unless told otherwise: 1 for PPO-FHTD (its heads do not discount)."""
    return variants.default_gamma_critic(variants.variant(algorithm))


def default_actor_weighting(algorithm: str) -> str:
    """The actor weighting an algorithm has unless told otherwise: `gamma_actor^t` for DisPPO and AuxPPO."""
    return variants.variant(algorithm).actor_weighting


def stack_hparams(grid: Sequence[HParams]) -> HParams:
    """Stacks single-run hyper-parameters into a grid with a leading axis."""
    if not grid:
        raise ValueError("stack_hparams needs at least one configuration")
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *grid)


def _bad(name: str, values: np.ndarray, ok: np.ndarray, allowed: str) -> None:
    if not np.all(ok):
        bad = np.asarray(values)[~ok] if np.ndim(values) else values
        index = np.argwhere(~ok)[0].tolist() if np.ndim(values) else []
        where = f" (grid index {index})" if index else ""
        raise ValueError(f"{name} = {readable(np.ravel(bad)[0])!r}{where} is not allowed: {allowed}")


def _column(value) -> np.ndarray:
    """`value(row)` of each row of `VARIANTS`, indexed by algorithm id: checks a whole grid at once."""
    return np.array([value(row) for row in VARIANTS.values()])


def _names(where) -> str:
    """The algorithms whose row satisfies `where(row)`, for messages."""
    return ", ".join(name for name, row in VARIANTS.items() if where(row))


def _rows_by(field: str) -> str:
    """One field of the table for messages: 'mc for ppo, dis_ppo, aux_ppo; td for ppo_td, ...'."""
    groups: dict[Any, list[str]] = {}
    for name, row in VARIANTS.items():
        groups.setdefault(getattr(row, field), []).append(name)
    return "; ".join(f"{value} for {', '.join(names)}" for value, names in groups.items())


def check_hparams(hp: HParams, static: StaticConfig | None = None) -> None:
    """Raises ValueError naming the first invalid value (single run or stacked grid).

    Each run's `critic_target`, `aux_head` and `advantage_discount` must be its
    algorithm's row of `VARIANTS` (`variants.traced_fields`), and its other values
    ones the row allows.  With `static`, also checks the bounds that the program's
    shapes set: `1 <= horizon <= h_max` for FHTD targets and `0 <= n_extra <= n_max`
    for runs with extra transitions.
    """
    leaves = {name: np.asarray(getattr(hp, name)) for name in HPARAM_FIELDS}
    if any(isinstance(v, jax.core.Tracer) for v in leaves.values()):
        raise TypeError("check_hparams needs concrete values, not traced ones")
    for name, ids in NAMED_FIELDS.items():
        v = leaves[name]
        _bad(name, v, (v >= 0) & (v < len(ids)), f"ids 0..{len(ids) - 1} = {ids}")
    for knob in KNOBS:
        if knob.bound is not None:
            _bad(knob.name, leaves[knob.name], BOUNDS[knob.bound][0](leaves[knob.name]), knob.allowed)
    _check_row(leaves)
    alg = leaves["algorithm"]
    fhtd = leaves["critic_target"] == FHTD_TARGET
    extra = _column(lambda r: r.extra_transitions)[alg]
    h, n = leaves["horizon"], leaves["n_extra"]
    _bad("n_extra", n, extra | (n == 0), f"0 unless the algorithm is {_names(lambda r: r.extra_transitions)}")
    gc = leaves["gamma_critic"]
    _bad("gamma_critic", gc, ~fhtd | (gc == 1), f"1 for {_names(lambda r: r.critic_target == 'fhtd')} (its heads "
         "bootstrap without discount)")  # fmt: skip
    w, branch = leaves["actor_weighting"], leaves["td_ex_branch"]
    own = _column(lambda r: ACTOR_WEIGHTINGS.index(r.actor_weighting))[alg]
    _bad("actor_weighting", w, _column(lambda r: r.any_weighting)[alg] | (w == own),
         f"the algorithm's own ({_rows_by('actor_weighting')}); {_names(lambda r: r.any_weighting)} may take any")
    _bad("td_ex_branch", branch, extra | (branch == PAPER_BRANCH),
         f"'paper' unless the algorithm is {_names(lambda r: r.extra_transitions)}")  # fmt: skip
    if static is None:
        return
    _bad("horizon", h, ~fhtd | (h <= static.h_max), f"<= h_max = {static.h_max} of the static config for "
         f"{_names(lambda r: r.critic_target == 'fhtd')}")  # fmt: skip
    _bad("n_extra", n, ~extra | (n <= static.n_max), f"<= n_max = {static.n_max} of the static config")


def _check_row(leaves: dict[str, np.ndarray]) -> None:
    """The traced fields of the variant table are each run's algorithm's row (`variants.traced_fields`)."""
    alg, target, aux = leaves["algorithm"], leaves["critic_target"], leaves["aux_head"]
    own_target = _column(lambda r: CRITIC_TARGETS.index(r.critic_target))[alg]
    _bad("critic_target", target, target == own_target,
         f"the algorithm's own (ids of {CRITIC_TARGETS}: {_rows_by('critic_target')})")  # fmt: skip
    _bad("aux_head", aux, aux == _column(lambda r: int(r.aux_head))[alg],
         f"the algorithm's own (1 for {_names(lambda r: r.aux_head)}, 0 for the others)")  # fmt: skip
    discount, gamma_critic = leaves["advantage_discount"], leaves["gamma_critic"]
    own = np.where(_column(lambda r: r.advantage_discount == variants.CRITIC_DISCOUNT)[alg], gamma_critic,
                   _column(lambda r: variants.advantage_discount(r, np.nan)).astype(np.float32)[alg])  # fmt: skip
    _bad("advantage_discount", discount, discount == own,
         f"the algorithm's own ({_rows_by('advantage_discount')})")  # fmt: skip


def hparams_table(hp: HParams) -> list[dict[str, Any]]:
    """Readable per-configuration rows of a (stacked or single) HParams.

    Ids become names; `advantage_discount` is the discount of the actor's delta that the
    run uses (1 for PPO-TD-Ex and PPO-FHTD, `gamma_critic` otherwise).  The algorithm's
    name stands for the rest of its row (`ROW_ONLY_FIELDS`), which the table leaves out.
    A float reads as the value given (`checks.readable`: 0.99, not float32's 0.9900000095367432).
    """
    names = [name for name in HPARAM_FIELDS if name not in ROW_ONLY_FIELDS]
    leaves = {name: np.atleast_1d(np.asarray(getattr(hp, name))) for name in names}
    rows = []
    for i in range(len(leaves["algorithm"])):
        row = {name: readable(leaves[name][i]) for name in names}
        for name, values in NAMED_FIELDS.items():
            row[name] = values[row[name]]
        row["flip_t0"] = None if row["flip_t0"] == envs.NO_FLIP else row["flip_t0"]
        rows.append(row)
    return rows


def as_arrays(hp: HParams) -> HParams:
    """Device arrays with the dtypes the program expects."""
    return jax.tree.map(jnp.asarray, hp)
