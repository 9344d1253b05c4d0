"""Static configuration (shapes and loop lengths) and the traced hyper-parameters.

Everything the paper varies is a field of `HParams`, a pytree of arrays, so a
grid of configurations is one `vmap` axis.  `StaticConfig` holds only what sets
shapes or loop lengths; two programs with equal `StaticConfig` share one
compilation.  Validation happens here, on concrete values, before anything is
traced or compiled.
"""

from __future__ import annotations

import dataclasses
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
    rollout_length: int = 2048
    num_envs: int = 1
    epochs: int = 10
    num_minibatches: int = 32
    hidden_sizes: tuple[int, ...] = (64, 64)
    h_max: int = 0
    n_max: int = 0
    episode_window: int = 100
    metric_window: int = 10
    warp_runs: int = 1  # on warp: the runs the program vmaps over (sizes its shared contact buffer)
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
        for name in ("rollout_length", "num_envs", "epochs", "num_minibatches", "metric_window"):
            check_int(name, getattr(self, name), minimum=1)
        check_int("h_max", self.h_max, minimum=0)
        check_int("n_max", self.n_max, minimum=0)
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


@struct.dataclass
class HParams:
    """Traced hyper-parameters of one run (or, stacked, of a grid of runs).

    `gamma_actor` weights the actor terms by `gamma_actor**t` (DisPPO: the
    whole loss; AuxPPO: `gamma**t` on the main head, `1 - gamma**t` on the aux
    head); `gamma` is the objective's discount, used for the discounted-return
    metric.  `horizon` and `fhtd_param` matter only for PPO-FHTD, `n_extra`
    and `td_ex_branch` (an index of `TD_EX_BRANCHES`) only for PPO-TD-Ex.
    `actor_weighting` (an index of `ACTOR_WEIGHTINGS`) is the main actor term's
    weight.  `flip_t0` is the reward flip step (`envs.NO_FLIP`: none).

    `critic_target` (an index of `CRITIC_TARGETS`), `aux_head` (1: the aux term
    joins the actor loss) and `advantage_discount` (the `gamma` of the actor's
    `delta_t(gamma)`) are the algorithm's row of `VARIANTS` (`variants.traced_fields`):
    the core reads them, never `algorithm`, which names the row for reports.
    """

    algorithm: jax.Array
    gamma_actor: jax.Array
    gamma_critic: jax.Array
    gamma: jax.Array
    horizon: jax.Array
    fhtd_param: jax.Array
    n_extra: jax.Array
    lr_actor: jax.Array
    critic_lr_ratio: jax.Array
    flip_t0: jax.Array
    gae_lambda: jax.Array
    kl_threshold: jax.Array
    clip_epsilon: jax.Array
    actor_weighting: jax.Array
    td_ex_branch: jax.Array
    critic_target: jax.Array
    aux_head: jax.Array
    advantage_discount: jax.Array

    @property
    def lr_critic(self) -> jax.Array:
        return self.lr_actor * self.critic_lr_ratio


INT_FIELDS = ("algorithm", "horizon", "fhtd_param", "n_extra", "flip_t0", "actor_weighting", "td_ex_branch",
              "critic_target", "aux_head")  # fmt: skip
NAMED_FIELDS = {"algorithm": ALGORITHMS, "actor_weighting": ACTOR_WEIGHTINGS, "td_ex_branch": TD_EX_BRANCHES}
HPARAM_FIELDS = tuple(f.name for f in dataclasses.fields(HParams))
# What the algorithm's name says in a results table: its row's critic target and aux head.
ROW_ONLY_FIELDS = ("critic_target", "aux_head")


def hparams(
    algorithm: str = "ppo",
    *,
    gamma_actor: float = 1.0,
    gamma_critic: float | None = None,
    gamma: float | None = None,
    horizon: int = 1,
    fhtd_param: int = 1,
    n_extra: int = 0,
    lr_actor: float = 3e-4,
    critic_lr_ratio: float = 3.0,
    flip_t0: int | None = None,
    gae_lambda: float = 0.0,
    kl_threshold: float = 1.5 * 0.01,
    clip_epsilon: float = 0.2,
    actor_weighting: str | None = None,
    td_ex_branch: str = "paper",
) -> HParams:
    """One run's hyper-parameters from readable values (the paper's defaults).

    The algorithm's row of `VARIANTS` sets the traced fields the core reads
    (`variants.traced_fields`).  `gamma_critic` defaults to 0.99, and to 1 for PPO-FHTD,
    whose heads bootstrap without discount (it must be 1 there).  `gamma` (objective discount, for the
    discounted-return metric) defaults to `gamma_critic`.  `flip_t0=None` is no
    flip; `envs.flip_step(gamma)` gives the paper's `t0`.  The KL gate skips the
    actor step when the approximate KL exceeds `kl_threshold` (1.5 x 0.01, the
    reference's choice; the paper says 0.01).  `actor_weighting` (one of
    `ACTOR_WEIGHTINGS`) defaults to the algorithm's: "discount" for DisPPO and
    AuxPPO, "none" otherwise; DisPPO may take any.  `td_ex_branch` is one of
    `TD_EX_BRANCHES`.
    """
    row = variants.variant(algorithm)
    if gamma_critic is None:
        gamma_critic = variants.default_gamma_critic(row)
    if actor_weighting is None:
        actor_weighting = row.actor_weighting
    for name, value in (("actor_weighting", actor_weighting), ("td_ex_branch", td_ex_branch)):
        if value not in NAMED_FIELDS[name]:
            raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(NAMED_FIELDS[name])}")
    values = dict(
        algorithm=ALGORITHMS.index(algorithm),
        gamma_actor=gamma_actor,
        gamma_critic=gamma_critic,
        gamma=gamma_critic if gamma is None else gamma,
        horizon=horizon,
        fhtd_param=fhtd_param,
        n_extra=n_extra,
        lr_actor=lr_actor,
        critic_lr_ratio=critic_lr_ratio,
        flip_t0=envs.resolve_flip_t0(flip_t0),
        gae_lambda=gae_lambda,
        kl_threshold=kl_threshold,
        clip_epsilon=clip_epsilon,
        actor_weighting=ACTOR_WEIGHTINGS.index(actor_weighting),
        td_ex_branch=TD_EX_BRANCHES.index(td_ex_branch),
        **variants.traced_fields(row, gamma_critic),
    )
    hp = HParams(**{k: np.asarray(v, np.int32 if k in INT_FIELDS else np.float32) for k, v in values.items()})
    check_hparams(hp)
    return hp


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
    alg = leaves["algorithm"]
    _bad("algorithm", alg, (alg >= 0) & (alg < len(ALGORITHMS)), f"ids 0..{len(ALGORITHMS) - 1} = {ALGORITHMS}")
    for name in ("gamma_actor", "gamma_critic", "gamma", "gae_lambda"):
        v = leaves[name]
        _bad(name, v, np.isfinite(v) & (v >= 0) & (v <= 1), "a number in [0, 1]")
    for name in ("lr_actor", "critic_lr_ratio", "kl_threshold", "clip_epsilon"):
        v = leaves[name]
        _bad(name, v, np.isfinite(v) & (v > 0), "a number > 0")
    _check_row(leaves)
    fhtd = leaves["critic_target"] == FHTD_TARGET
    extra = _column(lambda r: r.extra_transitions)[alg]
    h, p, n = leaves["horizon"], leaves["fhtd_param"], leaves["n_extra"]
    _bad("horizon", h, h >= 1, "an integer >= 1")
    _bad("fhtd_param", p, (p == 1) | (p == 2), "1 or 2")
    _bad("n_extra", n, n >= 0, "an integer >= 0")
    _bad("n_extra", n, extra | (n == 0), f"0 unless the algorithm is {_names(lambda r: r.extra_transitions)}")
    gc = leaves["gamma_critic"]
    _bad("gamma_critic", gc, ~fhtd | (gc == 1), f"1 for {_names(lambda r: r.critic_target == 'fhtd')} (its heads "
         "bootstrap without discount)")  # fmt: skip
    w, branch = leaves["actor_weighting"], leaves["td_ex_branch"]
    _bad("actor_weighting", w, (w >= 0) & (w < len(ACTOR_WEIGHTINGS)), f"ids 0..{len(ACTOR_WEIGHTINGS) - 1} = "
         f"{ACTOR_WEIGHTINGS}")  # fmt: skip
    own = _column(lambda r: ACTOR_WEIGHTINGS.index(r.actor_weighting))[alg]
    _bad("actor_weighting", w, _column(lambda r: r.any_weighting)[alg] | (w == own),
         f"the algorithm's own ({_rows_by('actor_weighting')}); {_names(lambda r: r.any_weighting)} may take any")
    _bad("td_ex_branch", branch, (branch == PAPER_BRANCH) | (branch == REFERENCE_BRANCH),
         f"ids 0..{len(TD_EX_BRANCHES) - 1} = {TD_EX_BRANCHES}")  # fmt: skip
    _bad("td_ex_branch", branch, extra | (branch == PAPER_BRANCH),
         f"'paper' unless the algorithm is {_names(lambda r: r.extra_transitions)}")  # fmt: skip
    t0 = leaves["flip_t0"]
    _bad("flip_t0", t0, t0 >= 0, "an integer >= 0 (or None for no flip)")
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
