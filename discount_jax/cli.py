"""The `discount-jax` command: train, sweep, plot, mrp, report, compact.

Every subcommand's parser and its handler are here; the library never imports this module.  A handler imports
what it runs when it runs, so that `discount-jax --help` loads only what the parsers need.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Sequence

from discount_jax import config as cfg
from discount_jax import envs, experiment as exp_mod, interrupts, quiet
from discount_jax.checks import check_int
from discount_jax.envs import linesearch
from discount_jax.checkpoints import CheckpointError

DEBUG_ENV = "DISCOUNT_JAX_DEBUG"  # set to 1 for the traceback of an error the command reports in one line
CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"  # JAX's own variable: where set (empty: no cache), the command keeps it


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train one configuration over several seeds and write its table")
    p.add_argument("--task", required=True, help=f"one of {', '.join(envs.TASKS)}")
    p.add_argument("--algorithm", default="ppo", help=f"one of {', '.join(cfg.ALGORITHMS)}")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (0..n-1), one compiled program")
    p.add_argument("--total-steps", type=int, default=cfg.PAPER_STEPS,
                   help=f"env steps per seed; the default is the paper's {cfg.PAPER_STEPS:,} (977 iterations of 2048, "
                        "the first multiple >= 2e6): hours on a CPU")  # fmt: skip
    add_static_flags(p)
    add_env_flags(p, backend=True, task=True)
    add_hparam_flags(p)
    p.add_argument("--flip", action="store_true", help="flip rewards after t0 = flip_step(gamma)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--format", choices=("csv", "parquet"), default="csv")
    p.add_argument("--force", action="store_true", help="write into an existing non-empty directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_hparam_flags(parser: argparse.ArgumentParser) -> None:
    """A flag per hyper-parameter of `config.KNOBS`, its `dest` the keyword, its default and help the knob's."""
    for knob in cfg.KNOBS:
        parser.add_argument(flag(knob.name), type=knob.kind, default=knob.default, choices=knob.choices or None,
                            help=knob.help_text)  # fmt: skip


def add_static_flags(parser: argparse.ArgumentParser) -> None:
    """A flag per declared size of `config.StaticConfig` (`config.SIZE_FIELDS`) that the run does not derive."""
    for name, field in cfg.SIZE_FIELDS.items():
        meta = field.metadata
        if meta["derived"]:
            continue
        kind = _int_tuple if meta["kind"] is tuple else meta["kind"]
        default = ",".join(map(str, field.default)) if meta["kind"] is tuple else field.default
        parser.add_argument(flag(name), type=kind, default=field.default, help=f"{meta['help']} (default: {default})",
                            metavar="N,..." if kind is _int_tuple else None)  # fmt: skip


def _int_tuple(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _task_kwargs(text: str) -> tuple[tuple[str, object], ...]:
    """`NAME=VALUE,...` -> pairs, each value a Python literal (`length=8`)."""
    import ast

    bad = argparse.ArgumentTypeError(f"expected NAME=VALUE,... with Python literals, got {text!r}")
    pairs = []
    for item in (i for i in text.split(",") if i.strip()):
        name, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not name:
            raise bad
        try:
            pairs.append((name, ast.literal_eval(value)))
        except (ValueError, SyntaxError):
            raise bad from None
    return tuple(pairs)


def add_env_flags(parser: argparse.ArgumentParser, *, backend: bool = False, task: bool = False) -> None:
    """Every env flag (train, sweep and benchmarks/bench.py), `--backend` too where the command takes one, and
    `--time-limit` and `--task-kwargs` where it runs one task (`task`).

    Each flag's `dest` is the `envs.EnvConfig` field it sets and its default None, or the field's own
    default where the flag only switches it (`--mjx-impl`, `--no-clip-actions`), so that
    `env_config_from_args` reads every flag back by name.  A new env setting is a field of `EnvConfig`
    and a flag here; nothing else changes.
    """

    def solver(text: str) -> tuple[int, int]:
        try:
            iterations, ls_iterations = (int(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected IT,LS (two integers), got {text!r}") from None
        return iterations, ls_iterations

    if backend:
        parser.add_argument("--backend", default="mjx")
    if task:
        parser.add_argument("--time-limit", type=int, default=None, metavar="T",
                            help=f"steps after which an episode ends (default {envs.DEFAULT_TIME_LIMIT})")  # fmt: skip
        parser.add_argument("--task-kwargs", type=_task_kwargs, default=None, metavar="NAME=VALUE,...",
                            help="options of the task, Python literals (the probe's length=8, a Brax task's)")  # fmt: skip
    parser.add_argument("--mjx-solver", type=solver, default=None, metavar="IT,LS",
                        help="opt-in: cap MuJoCo's solver and line-search iterations (changes the physics)")  # fmt: skip
    parser.add_argument("--mjx-linesearch-chunk", type=int, default=None, metavar="K",
                        help="MJX's line search in unrolled chunks of K that stop once the whole batch is done "
                             f"(same values; default {linesearch.DEFAULT_CHUNK}; 0: MJX's own loop)")  # fmt: skip
    parser.add_argument("--mjx-impl", choices=envs.MJX_IMPLS, default="jax",
                        help="MJX's implementation of the MuJoCo tasks: jax (the default) or warp "
                             "(MuJoCo Warp, opt-in, needs warp-lang; the same physics for the 4/50-solver tasks)")  # fmt: skip
    parser.add_argument("--start-pool", type=int, default=None, metavar="P",
                        help="each env draws its next P episode starts ahead, every env's at once when one runs "
                             f"out (the same values; default {envs.DEFAULT_START_POOL} on the MuJoCo tasks, none on "
                             "the probe; 0: a packed reset on every step where an episode ended)")  # fmt: skip
    parser.add_argument("--no-clip-actions", dest="clip_actions", action="store_false",
                        help="opt out of clipping each action to the task's action range before its step (the "
                             "reference's choice, the default); the task then charges control cost on the raw sample")  # fmt: skip
    parser.add_argument("--action-units", choices=envs.ACTION_UNITS, default=None,
                        help="the units actions are in: reference (the default: the control range, as the "
                             "reference's Gym tasks; the humanoids' control is clip(a, +-0.4)) or brax (Brax's "
                             "[-1, 1] rescaled onto it: 0.4 clip(a, +-1) on the humanoids); the same elsewhere")  # fmt: skip
    parser.add_argument("--reward-terms", choices=envs.REWARD_TERMS, default=None,
                        help="whose reward terms the MuJoCo tasks have: gym (the default: Gym v2's, the "
                             "reference's tasks, where Brax can set or we can compute them; docs/fidelity.md) or "
                             "brax (Brax's tasks as they are)")  # fmt: skip


def env_config_from_args(args: argparse.Namespace, base: envs.EnvConfig | None = None, *,
                         tasks: Sequence[str] = ()) -> envs.EnvConfig:  # fmt: skip
    """The env the flags of `add_env_flags` describe: `base` (default `EnvConfig()`) with every flag given.

    A flag left at None keeps `base`'s value.  The config is validated as it is made, and checked for each
    of `tasks` (MJX options on the probe are refused), so that bad input is a ValueError before anything
    compiles.
    """
    given = {name: value for name, value in vars(args).items() if name in envs.ENV_FIELDS and value is not None}
    env = (base or envs.EnvConfig()).replace(**given)
    for task in tasks:
        env.check_task(task)
    return env


def train_run(args: argparse.Namespace) -> dict:
    """`dj.run`'s keywords from `train`'s flags: every hyper-parameter and size flag by its name, the env's."""
    options = {name: getattr(args, name) for name in (*cfg.HPARAM_KWARGS, *cfg.SIZE_FIELDS) if hasattr(args, name)}
    if options["flip_t0"] is None and args.flip:
        gamma = args.gamma if args.gamma is not None else args.gamma_critic  # `hparams`' defaults
        options["flip_t0"] = envs.flip_step(cfg.default_gamma_critic(args.algorithm) if gamma is None else gamma)
    env = env_config_from_args(args)
    return dict(algorithm=args.algorithm, seeds=args.seeds, total_steps=args.total_steps, **options, **env.values())


def _train(args: argparse.Namespace) -> int:
    from discount_jax import api, results

    run = train_run(args)
    api.resolve_run(args.task, **run)  # bad input is refused before --out is made
    table = args.out / f"results.{args.format}"
    results.check_table_format(table)  # a missing Parquet engine too, before the work
    with results.removed_on_failure(args.out):  # stopped or failed, it leaves no --out it made, nothing half-made
        _train_into(args, run, table)
    return 0


def _train_into(args: argparse.Namespace, run: dict, table: Path) -> None:
    """`train`'s work: `--out` made and probed with a real write, the training, its table and `config.json`."""
    from discount_jax import api, results

    out = results.prepare_out_dir(args.out, force=args.force)
    start = time.perf_counter()
    try:
        frame = api.run(args.task, progress=not args.no_progress, **run)
    except interrupts.Interrupted as stop:
        raise stop.at("training")
    results.atomic_write_table(table, frame)
    results.atomic_write_json(
        out / "config.json",
        {
            "command": "train",
            "task": args.task,
            "algorithm": args.algorithm,
            "seeds": args.seeds,
            "static": frame.attrs["static"],
            "hparams": {k: frame[k].iloc[0] for k in cfg.HPARAM_KWARGS if k in frame},
            "versions": results.package_versions(),
            "device": results.device_description(),
            "wall_time_s": time.perf_counter() - start,
            "train_time_s": frame.attrs["wall_time_s"],
        },
    )
    last = frame[frame.iteration == frame.iteration.max()]
    print(f"wrote {out}: {len(frame)} rows; final mean episode_return {last.episode_return.mean():.3f}")


def _add_mrp(sub) -> None:
    p = sub.add_parser("mrp", help="the chain-MRP representation-error experiment (no learning)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--trials", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true")


def _mrp(args: argparse.Namespace) -> int:
    from discount_jax import mrp, results

    with results.removed_on_failure(args.out):
        mrp.mrp_main(str(args.out), trials=args.trials, seed=args.seed, force=args.force)
    print(f"wrote {args.out}")
    return 0


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="paper-style figures (PNG) from a results directory")
    p.add_argument("dir", type=Path)
    p.add_argument("--force", action="store_true", help="overwrite existing figures")


def _plot(args: argparse.Namespace) -> int:
    from discount_jax import plots, results

    if not args.dir.is_dir():
        raise ValueError(f"{args.dir} is not a directory (give a sweep's or train's output directory)")
    if results.result_table_path(args.dir) is None or not (args.dir / "config.json").is_file():
        inside = sorted(str(p.parent) for p in args.dir.glob("*/config.json") if results.result_table_path(p.parent))
        hint = f"; it holds results in: {', '.join(inside)} (plot each of them)" if inside else ""
        raise ValueError(f"{args.dir} holds no results (a results table, {' or '.join(results.RESULT_TABLES)}, with "
                         f"a config.json beside it){hint}")  # fmt: skip

    with results.removed_on_failure(args.dir / "plots"):
        drawn = plots.plot_dir(args.dir, force=args.force)
    for path in drawn:
        print(f"wrote {path}")
    return 0


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="check the paper's claims against sweep results: REPORT.md and its figures")
    p.add_argument("dirs", nargs="+", type=Path, metavar="RESULTS_DIR",
                   help="sweep results: every results.csv with a config.json beside it, at any depth")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, help="report directory (default: the first RESULTS_DIR/report)")
    p.add_argument("--mrp", type=Path, default=None, metavar="MRP_DIR",
                   help="`discount-jax mrp`'s output for claim 8 (default: any mrp.csv under RESULTS_DIR)")  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace an existing report in --out")
    p.add_argument("--bootstrap-reps", type=int, default=10_000, help="bootstrap resamples per interval")
    p.add_argument("--margin", type=float, default=0.1, metavar="SHARE",
                   help="each task's margin δ as a share of its score range (default 0.1)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument("--no-figures", action="store_true")


def _report(args: argparse.Namespace) -> int:
    from discount_jax import report, results

    with results.removed_on_failure(args.out if args.out is not None else report.default_out(args.dirs)):
        path = report.make_report(args.dirs, args.out, mrp_dir=args.mrp, force=args.force,
                                  reps=args.bootstrap_reps, seed=args.seed, margin_share=args.margin,
                                  figures=not args.no_figures)  # fmt: skip
    print(f"wrote {path}")
    return 0


def _add_campaign(sub) -> None:
    p = sub.add_parser("campaign", help="the reproduction campaign: its plan and state, and a GPU call's jobs")
    p.add_argument("action", choices=("status", "next", "restore", "ingest"),
                   help="status: the plan as a table with its projection; next: the jobs a GPU call runs (NAME "
                        "and sweep arguments per line); restore NAME --out DIR: a job's sweep directory from the "
                        "committed files; ingest DIR...: sweep directories brought back, committed stage by stage")  # fmt: skip
    p.add_argument("names", nargs="*", help="restore: the job; ingest: sweep directories named by their job")
    p.add_argument("--root", type=Path, default=Path("reproduction"), help="the committed results (default: reproduction)")
    p.add_argument("--count", type=int, default=3, help="next: how many jobs (default 3)")
    p.add_argument("--in-flight", default="", help="next: comma-separated jobs whose state is at hand, first")
    p.add_argument("--no-warp", action="store_true", help="next: no job on MuJoCo Warp (not installed)")
    p.add_argument("--out", type=Path, default=None, help="restore: the sweep directory to make")
    p.add_argument("--commit", default=None, help="ingest: the commit that made the results (default: HEAD)")
    p.add_argument("--stages", action="store_true", help="status: one row per stage")


def _campaign(args: argparse.Namespace) -> int:
    import subprocess

    import pandas as pd

    from discount_jax import campaign

    if args.action == "status":
        table = campaign.plan_table(args.root)
        with pd.option_context("display.width", 200, "display.max_rows", 500, "display.max_columns", 20):
            print((table if args.stages else campaign.job_table(table)).to_string(index=False))
            print("\nGPU-hours of the campaign (measured where done, estimated elsewhere; estimates from "
                  f"{args.root / campaign.COSTS}):\n{campaign.projection(table).to_string(index=False)}")  # fmt: skip
            whole = pd.concat([campaign.projection(campaign.plan_table(args.root, campaign.whole_paper(scale)))
                               for scale in ("fast", campaign.ONE_ENV_SCALE, "paper")])  # fmt: skip
            print(f"\nGPU-hours of every figure on every task, per scale:\n{whole.to_string(index=False)}")
        return 0
    if args.action == "next":
        check_int("--count", args.count, minimum=1)
        flight = [n for n in args.in_flight.split(",") if n]
        for job in campaign.next_jobs(args.root, args.count, in_flight=flight, warp=not args.no_warp):
            print(job.name, *job.sweep_args())
        return 0
    if args.action == "restore":
        if len(args.names) != 1 or args.out is None:
            raise ValueError("campaign restore takes one job name and --out DIR")
        restored = campaign.restore_sweep(args.root, campaign.job_named(args.names[0]), args.out)
        print("resume" if restored else "new")
        return 0
    commit = args.commit or subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                           text=True, check=True).stdout.strip()  # fmt: skip
    for directory in args.names:
        job = campaign.job_named(Path(directory).name)
        written = campaign.ingest(args.root, job, Path(directory), commit=commit)
        print(f"{job.name}: {', '.join(written) if written else 'nothing newly finished'}")
    return 0


def _add_compact(sub) -> None:
    p = sub.add_parser("compact", help="results small enough to commit: each run's table at <= N iterations, gzipped")
    p.add_argument("source", type=Path, help="sweep results (every results table with a config.json beside it)")
    p.add_argument("dest", type=Path)
    p.add_argument("--points", type=int, default=100, help="iterations kept per run, the last always (default 100)")
    p.add_argument("--force", action="store_true", help="write into an existing non-empty DEST")


def _compact(args: argparse.Namespace) -> int:
    from discount_jax import results

    with results.removed_on_failure(args.dest):
        written = results.compact_results(args.source, args.dest, points=args.points, force=args.force)
    for path in written:
        print(f"wrote {path}")
    return 0


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="run experiments' grids x seeds, with the learning-rate search")
    p.add_argument("experiment", help="a name in experiments/, the path of an experiment file, a comma-separated "
                                      "list of them or 'all' (the paper's figures): several share programs, outputs in OUT/NAME/")  # fmt: skip
    p.add_argument("--scale", default="tiny", help=f"one of {', '.join(exp_mod.SCALES)}")
    p.add_argument("--tasks", default=None, help="comma-separated tasks: run only these of the experiments' tasks")
    p.add_argument("--configs", default=None,
                   help="comma-separated configurations (labels, or positions 0, 1, ...) of one experiment: run only "
                        "these, a part of its grid (each chooses its learning rates from its own search runs)")  # fmt: skip
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--resume", action="store_true", help="continue a killed sweep in --out")
    p.add_argument("--force", action="store_true", help="start anew in a non-empty --out")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first")
    p.add_argument("--envs-per-run", type=int, default=1, metavar="E",
                   help="opt-in protocol: E envs per run, rollout length / E each (the same transitions per "
                        "iteration, 1/E of the sequential steps); the paper's is 1")  # fmt: skip
    p.add_argument("--time-budget", type=float, default=None, metavar="S",
                   help="stop at the last chunk boundary before S seconds from now, checkpointed (exit 75); "
                        "--resume continues there")  # fmt: skip
    add_env_flags(p)


def experiments_named(spec: str) -> list[exp_mod.Experiment]:
    """`NAME`, `PATH`, `A,B,...` or `all` (every figure of the paper in experiments/) -> the experiments."""
    names = exp_mod.paper_experiments() if spec == "all" else [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise ValueError(f"no experiment in {spec!r}: give a name, a path, a comma-separated list or 'all'")
    return [exp_mod.load_experiment(n) for n in names]


def on_tasks(experiments: list[exp_mod.Experiment], tasks: tuple[str, ...], scale_name: str) -> list:
    """The experiments restricted to `tasks` (those that run none of them are left out)."""
    for task in tasks:
        if task not in envs.TASKS:
            raise ValueError(f"--tasks: unknown task {task!r}; allowed: {', '.join(envs.TASKS)}")
    kept = [r for r in (e.on_tasks(tasks, scale_name) for e in experiments) if r is not None]
    if not kept:
        runs = sorted({t for e in experiments for t in e.tasks_at(scale_name)})
        raise ValueError(f"--tasks {','.join(tasks)}: no experiment runs any of them at this scale (they run "
                         f"{', '.join(runs)})")  # fmt: skip
    return kept


def _sweep(args: argparse.Namespace) -> int:
    import jax

    from discount_jax import programs, runner, sweep

    if args.distributed:
        jax.distributed.initialize()
    experiments = experiments_named(args.experiment)
    if args.tasks:
        experiments = on_tasks(experiments, tuple(t.strip() for t in args.tasks.split(",") if t.strip()), args.scale)
    if args.configs:
        if len(experiments) != 1:
            raise ValueError(f"--configs takes one experiment, got {len(experiments)}: {args.experiment}")
        experiments = [experiments[0].on_configs(args.configs.split(","))]
    base = exp_mod.get_scale(args.scale)
    tasks = list(dict.fromkeys(t for e in experiments for t in e.tasks_at(args.scale)))
    env = env_config_from_args(args, base.env, tasks=tasks)
    scale = exp_mod.with_options(base, envs_per_run=args.envs_per_run, env=env)
    if env.mjx_impl == "warp":
        programs.check_warp_devices(len(jax.devices()))
    if args.time_budget is not None and not args.time_budget > 0:
        raise ValueError(f"--time-budget must be a positive number of seconds, got {args.time_budget}")
    try:
        tables = sweep.run_sweeps(experiments, args.scale, args.out, scale=scale, resume=args.resume,
                                  force=args.force, progress=not args.no_progress, plot=not args.no_plot,
                                  time_budget=args.time_budget)  # fmt: skip
    except runner.TimeLimitReached as stop:
        from discount_jax import checkpoints  # noqa: PLC0415

        print(f"discount-jax sweep: {stop}; {checkpoints.describe_progress(args.out)}; continue with the same "
              "command and --resume (without --force)", flush=True)  # fmt: skip
        return TIME_LIMIT_EXIT
    for experiment in experiments:
        where = args.out if len(experiments) == 1 else args.out / experiment.name
        _say_sweep_results(experiment, tables[experiment.name], where, figures=not args.no_plot)
    if args.scale in exp_mod.NOT_PAPER_PROTOCOL:
        print(f"scale {args.scale}: {exp_mod.NOT_PAPER_PROTOCOL[args.scale]}")
    print(f"next: the paper's claims against these results: discount-jax report {shlex.quote(str(args.out))}")
    return 0


TIME_LIMIT_EXIT = 75  # sysexits' EX_TEMPFAIL: stopped at --time-limit, to be resumed


def _say_sweep_results(experiment: exp_mod.Experiment, table, where: Path, *, figures: bool) -> None:
    """An experiment's final metric per configuration, and where its outputs are."""
    final = table[(table.stage == "final") & (table.iteration == table.iteration.max())]
    seeds = final.groupby(["task", "flip", "config"], sort=False)["seed"].nunique()
    summary = final.groupby(["task", "flip", "config"], sort=False)[experiment.metric].mean()
    print(f"{experiment.name}: final {experiment.metric}, mean over {_count(seeds)} seeds per configuration "
          f"(the last iteration of the final stage):\n{summary.to_string()}")  # fmt: skip
    print(f"{experiment.name}: results in {where / 'results.csv'}, chosen learning rates in "
          f"{where / 'chosen_lr.csv'}, configuration in {where / 'config.json'}")  # fmt: skip
    drawn = sorted((where / "plots").glob("*.png")) if figures else []
    if drawn:
        print(f"{experiment.name}: figures {', '.join(str(f) for f in drawn)}")


def _count(values) -> str:
    """`n`, or `a-b` where the configurations have different counts."""
    low, high = int(values.min()), int(values.max())
    return f"{low}" if low == high else f"{low}-{high}"


COMMANDS = {"train": (_add_train, _train), "sweep": (_add_sweep, _sweep), "plot": (_add_plot, _plot),
            "mrp": (_add_mrp, _mrp), "report": (_add_report, _report), "compact": (_add_compact, _compact),
            "campaign": (_add_campaign, _campaign)}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="discount-jax", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true",
                        help=f"show the traceback of an error reported in one line (or set {DEBUG_ENV}=1)")  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in COMMANDS.values():
        add(sub)
    for command in sub.choices.values():
        cache = command.add_mutually_exclusive_group()
        cache.add_argument("--compilation-cache", type=Path, default=None, metavar="DIR",
                           help="JAX's persistent compilation cache: a resumed or repeated command loads its compiled "
                                f"programs from it (default: ${CACHE_ENV} where set, else {default_cache_dir()})")  # fmt: skip
        cache.add_argument("--no-compilation-cache", action="store_true", help="compile every program anew")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs one command. Expected failures end in one line, `discount-jax CMD: error: ...`, exit 2; SIGINT and
    SIGTERM in one line that says what is on disk and how to continue, exit 130 and 143."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    quiet.filter_warnings()
    try:
        with interrupts.handling(), quiet.filtered_stderr():
            use_compilation_cache(args.compilation_cache, off=args.no_compilation_cache)
            return COMMANDS[args.command][1](args)
    except interrupts.Interrupted as stop:
        print(f"discount-jax {args.command}: {interrupted_line(args, argv, stop)}", file=sys.stderr, flush=True)
        if interrupts.busy():  # a compile still runs in a worker: tearing the interpreter down under it crashes
            sys.stdout.flush()
            os._exit(stop.exit_code)
        return stop.exit_code
    except Exception as error:
        if debug or not _expected(error):
            raise
        print(f"discount-jax {args.command}: error: {error_line(error)}", file=sys.stderr)
        return 2


def default_cache_dir() -> Path:
    """`$XDG_CACHE_HOME/discount-jax/jax`, or `~/.cache/discount-jax/jax` where that variable is unset."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "discount-jax" / "jax"


def use_compilation_cache(directory: Path | None, *, off: bool = False) -> str | None:
    """Points JAX's persistent compilation cache at `directory` (None: `$JAX_COMPILATION_CACHE_DIR` where set, else
    `default_cache_dir()`); returns the directory in use, None for none (`off`, or one that cannot be made).

    A program found there is loaded instead of compiled (a MuJoCo program: minutes on a CPU); JAX keys each by
    its computation, the compile options, the XLA flags and the versions, so a cached program is the program.
    """
    import jax

    if off:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    if directory is None and CACHE_ENV in os.environ:  # JAX has read it itself
        return os.environ[CACHE_ENV] or None
    directory = Path(directory) if directory is not None else default_cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f"discount-jax: compiling without a compilation cache: {error_line(error)}", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", str(directory))
    return str(directory)


def _expected(error: Exception) -> bool:
    """Failures a user causes or meets (bad input, the file system, a damaged checkpoint): one line, no traceback."""
    return isinstance(error, (ValueError, OSError, CheckpointError))


def error_line(error: Exception) -> str:
    """The one-line message of an expected error: an `OSError` as `what: path` (e.g. a read-only file system)."""
    if isinstance(error, OSError) and error.strerror and not isinstance(error, FileExistsError):
        return f"{error.filename}: {error.strerror}" if error.filename else error.strerror
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def interrupted_line(args: argparse.Namespace, argv: list[str], stop: interrupts.Interrupted) -> str:
    """What was interrupted, what is safely on disk, and the command that continues (sweep) or redoes it."""
    during = f" during {stop.where}" if stop.where else ""
    head = f"interrupted by {stop.signal_name}{during}"
    if args.command == "sweep":
        from discount_jax import checkpoints

        again = [a for a in argv if a != "--force"]
        again = again if "--resume" in again else [*again, "--resume"]
        return f"{head}; {checkpoints.describe_progress(args.out)}; continue with: {shlex.join(['discount-jax', *again])}"
    if args.command == "train":
        kept = "nothing was written (train keeps no checkpoint)"
    else:
        kept = "the files it had written are whole (each is written atomically)"
    return f"{head}; {kept}; run it again with: {shlex.join(['discount-jax', *argv])}"


if __name__ == "__main__":
    sys.exit(main())
