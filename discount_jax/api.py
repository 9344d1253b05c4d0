"""`discount_jax.run`: one configuration, vmapped over seeds, as a tidy DataFrame."""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
import pandas as pd

from discount_jax import config as cfg
from discount_jax import envs, interrupts, runner, variants
from discount_jax.checks import is_int
from discount_jax.progress import progress_bar
from discount_jax.train import chunk_length

PROGRESS_CHUNK = 25  # iterations per compiled chunk, between which `run` shows its progress and polls for signals

STATIC_FIELDS = cfg.STATIC_FIELDS + envs.ENV_FIELDS  # the env's options flat, as `make_env` takes them
HPARAM_KWARGS = cfg.HPARAM_KWARGS  # the declared hyper-parameters (`config.KNOBS`)


def resolve_seeds(seeds: int | Sequence[int]) -> list[int]:
    """`seeds` is a count (seeds 0..n-1) or an explicit list of non-negative integers."""
    if is_int(seeds, 1):
        return list(range(int(seeds)))
    if isinstance(seeds, (int, np.integer)):  # a count below 1, or a bool
        raise ValueError(f"seeds must be >= 1 (a count) or a non-empty list of seeds, got {seeds!r}")
    seeds = list(seeds)
    if not seeds or not all(is_int(s, 0) for s in seeds):
        raise ValueError(f"seeds must be a count >= 1 or a non-empty list of integers >= 0, got {seeds!r}")
    return [int(s) for s in seeds]


def metrics_frame(metrics: dict[str, Any], seeds: Sequence[int], extra: dict[str, Any] | None = None) -> pd.DataFrame:
    """Per-iteration metrics `[seed, iteration]` to rows `(seed, iteration, metric..., extra...)`."""
    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    n_seeds, n_iter = next(iter(arrays.values())).shape[:2]
    frame = pd.DataFrame(
        {
            "seed": np.repeat(np.asarray(seeds), n_iter),
            "iteration": np.tile(np.arange(1, n_iter + 1), n_seeds),
            **{k: v.reshape(n_seeds * n_iter) for k, v in arrays.items()},
        }
    )
    for key, value in (extra or {}).items():
        frame[key] = value
    return frame


def split_kwargs(kwargs: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Separates static options (the env's among them) from hyper-parameters; unknown names are an error."""
    static, hp = {}, {}
    for key, value in kwargs.items():
        if key in STATIC_FIELDS:
            static[key] = value
        elif key in HPARAM_KWARGS:
            hp[key] = value
        else:
            allowed = ", ".join(sorted(set(STATIC_FIELDS + HPARAM_KWARGS) - {"task", "total_steps"}))
            raise ValueError(f"unknown option {key!r}; allowed: {allowed}")
    return static, hp


def resolve_run(
    task: str,
    *,
    algorithm: str = "ppo",
    seeds: int | Sequence[int] = 1,
    total_steps: int = cfg.PAPER_STEPS,
    **options: Any,
) -> tuple[cfg.StaticConfig, cfg.HParams, list[int]]:
    """`run`'s static config, hyper-parameters and seeds, validated (ValueError naming the value): nothing compiles."""
    static_kw, hp_kw = split_kwargs(options)
    hp = cfg.hparams(algorithm, **hp_kw)
    static_kw.setdefault("h_max", variants.fhtd_heads(variants.variant(algorithm), int(hp.horizon), int(hp.fhtd_param)))
    static_kw.setdefault("n_max", int(hp.n_extra))  # 0 unless the row takes extra transitions
    seed_list = resolve_seeds(seeds)
    env = envs.EnvConfig(**{k: static_kw.pop(k) for k in envs.ENV_FIELDS if k in static_kw})
    if env.mjx_impl == "warp":
        static_kw.setdefault("warp_runs", len(seed_list))  # one program steps every seed's envs at once
    static = cfg.StaticConfig(task=task, total_steps=total_steps, env=env, **static_kw)
    cfg.check_hparams(hp, static)
    return static, hp, seed_list


def run(
    task: str,
    *,
    algorithm: str = "ppo",
    seeds: int | Sequence[int] = 1,
    total_steps: int = cfg.PAPER_STEPS,
    progress: bool = False,
    **options: Any,
) -> pd.DataFrame:
    """Trains one configuration for each seed in one compiled program; one row per (seed, iteration).

    `options` are static options (`rollout_length`, `num_envs`, `h_max`, ... of
    `StaticConfig`), the env's fields flat (`start_pool`, `mjx_impl`, ... of `envs.EnvConfig`, a
    convenience: they make the `StaticConfig`'s `env`) or hyper-parameters (`gamma_critic`, `horizon`,
    ... of `hparams`).  `h_max`/`n_max` default to what the configuration needs.
    The seeds are the runs of a sweep's program (`runner.start`: sharded over the devices, compiled once
    per shape), run in chunks of up to `PROGRESS_CHUNK` iterations, so that `progress` can show a bar and
    SIGINT or SIGTERM stop the run between two polls (`interrupts`).
    """
    static, hp, seed_list = resolve_run(task, algorithm=algorithm, seeds=seeds, total_steps=total_steps, **options)
    start = time.perf_counter()
    desc = f"{task} {algorithm} ({len(seed_list)} seed{'s' if len(seed_list) > 1 else ''})"
    with interrupts.polled():
        metrics = _run_in_chunks(static, hp, seed_list, desc, progress)
    wall = time.perf_counter() - start
    row = cfg.hparams_table(hp)[0]
    frame = metrics_frame(metrics, seed_list, {"task": task, **row})
    frame.attrs.update(static=static.values(), wall_time_s=wall)
    return frame


def _run_in_chunks(static: cfg.StaticConfig, hp: cfg.HParams, seeds: list[int], desc: str,
                   progress: bool) -> dict[str, np.ndarray]:  # fmt: skip
    """`train`'s metrics `[seed, iteration]`, in their own dtypes: the sweep's program (`runner.start`: one run
    per seed), driven chunk by chunk under a progress bar if `progress`."""
    chunk = chunk_length(static.num_iterations, PROGRESS_CHUNK)
    grid = cfg.stack_hparams([hp] * len(seeds))
    runs = runner.start(static, grid, seeds, chunk, name=desc, show=progress, sized=True)
    with progress_bar(static.num_iterations, desc, progress, 0) as bar:
        for c in range(runs.n_chunks):
            runs.step(c, bar)
    return runs.metrics(own_dtypes=True)
