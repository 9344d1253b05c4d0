"""`make_env(task, config)`: the wrapped environment of a task, built from one `EnvConfig`.

The raw task is chosen here, once (the probe, a Brax task, or a Brax task on MuJoCo Warp, whose worlds
share state), and the env holds it with its resolved config, from which it takes its transforms and its
reset scheme (masked resets or a start pool): its `step` never branches on any of them.
"""

from __future__ import annotations

from typing import Any

from discount_jax.envs import gym_terms, mjx_warp
from discount_jax.envs.config import ENV_FIELDS, EnvConfig
from discount_jax.envs.core import Env, EnvParams
from discount_jax.envs.tasks import BraxTask, ProbeTask, Task, brax_env


def make_env(task: str, config: EnvConfig | None = None, *, flip_t0: int | None = None, **options: Any) -> Env:
    """The wrapped environment for `task` (SPEC §1), configured by `config` (default: `EnvConfig()`).

    `task` is one of the six MuJoCo tasks (Brax's environments, any Brax backend by name) or `"probe"` (a
    pure-JAX chain, see `ProbeTask`).  `flip_t0` is the env's default flip step (None: no flip; `flip_step(gamma)`
    gives the paper's), its `params`; `reset` can replace them with traced per-run `EnvParams`.  `options` are `EnvConfig`
    fields, which replace the config's (`make_env("ant", start_pool=0)`), or else the task's own keywords,
    added to its `task_kwargs` (`make_env("probe", length=4)`).
    """
    config = with_options(config or EnvConfig(), options)
    params = EnvParams.create(flip_t0)
    built = config.resolved(task)
    if built.mjx_impl == "warp" and built.warp_worlds is None:
        raise ValueError("mjx_impl='warp' needs warp_worlds, the worlds stepped at once (an integer >= 1), got None")
    return Env(task_name=task, task=raw_task(task, built), config=built, params=params)


def with_options(config: EnvConfig, options: dict[str, Any]) -> EnvConfig:
    """`config` with `options`: an `EnvConfig` field replaces the config's, any other name joins `task_kwargs`."""
    fields = {k: v for k, v in options.items() if k in ENV_FIELDS}
    task_kwargs = {k: v for k, v in options.items() if k not in ENV_FIELDS}
    if task_kwargs:
        fields["task_kwargs"] = (*fields.get("task_kwargs", config.task_kwargs), *task_kwargs.items())
    return config.replace(**fields) if fields else config


def raw_task(task: str, config: EnvConfig) -> Task:
    """The raw task of a resolved config (`EnvConfig.resolved`)."""
    if task == "probe":
        return ProbeTask(**dict(config.task_kwargs))
    env = task_brax_env(task, config)
    if config.mjx_impl == "warp":  # no contact terms on warp (`EnvConfig.check_task`)
        return mjx_warp.WarpTask(task, env, config.warp_worlds, action_units=config.action_units)
    terms = gym_terms.GymTerms(task, env) if gym_terms.needs_contact_forces(task, config.reward_terms) else None
    return BraxTask(task, env, linesearch_chunk=config.mjx_linesearch_chunk or 0, action_units=config.action_units,
                    terms=terms)  # fmt: skip


def task_brax_env(task: str, config: EnvConfig) -> Any:
    """Brax's environment of a MuJoCo task as `config` builds it: its arguments at the reward terms' values
    (`gym_terms.brax_kwargs`: Gym v2's by default), the config's `task_kwargs` over them."""
    kwargs = {**gym_terms.brax_kwargs(task, config.reward_terms), **dict(config.task_kwargs)}
    return brax_env(task, config.backend, config.mjx_solver, **kwargs)
