"""Writing results: tidy tables, resolved configuration and versions, atomically, never over old results."""

from __future__ import annotations

import gzip
import io
import json
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from discount_jax.checks import check_int

PACKAGES = ("discount-jax", "jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint", "numpy")


def package_versions() -> dict[str, str]:
    """Versions of the packages a result depends on, plus Python and the JAX device."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    return out


def device_description() -> dict[str, Any]:
    devices = jax.devices()
    return {"platform": devices[0].platform, "device_kind": devices[0].device_kind, "device_count": len(devices)}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes `data` to a temporary file beside `path`, then renames it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


def atomic_write_json(path: Path, payload: dict[str, Any]) -> None:
    atomic_write_bytes(path, (json.dumps(_jsonable(payload), indent=2, sort_keys=True) + "\n").encode())


def atomic_write_figure(path: Path, figure: Any, **savefig: Any) -> None:
    """A matplotlib `figure` as PNG (`figure.savefig(..., format="png", **savefig)`), through `atomic_write_bytes`."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", **savefig)
    atomic_write_bytes(path, buffer.getvalue())


def atomic_write_table(path: Path, table: pd.DataFrame) -> None:
    """CSV for `.csv`, gzipped CSV for `.csv.gz` (written reproducibly: no time stamp), Parquet for `.parquet`."""
    path = Path(path)
    if path.name.endswith(".csv.gz"):
        atomic_write_bytes(path, gzip.compress(table.to_csv(index=False).encode(), compresslevel=9, mtime=0))
    elif path.suffix == ".parquet":
        buffer = io.BytesIO()
        table.to_parquet(buffer, index=False)
        atomic_write_bytes(path, buffer.getvalue())
    elif path.suffix == ".csv":
        atomic_write_bytes(path, table.to_csv(index=False).encode())
    else:
        raise ValueError(f"unknown table format {path.suffix!r} for {path}; allowed: .csv, .csv.gz, .parquet")


def is_unfinished_write(path: Path) -> bool:
    """A temporary file of `atomic_write_bytes` that a kill left behind (it never replaced its target)."""
    name = Path(path).name
    return name.startswith(".") and name.endswith(".tmp") and Path(path).is_file()


def prepare_out_dir(out: Path, *, force: bool = False, resume: bool = False, resumable: bool = False) -> Path:
    """Creates `out`, refusing an existing non-empty directory unless `force` or `resume`.

    A directory that holds only the temporary files of writes cut short by a kill counts as empty: a sweep
    killed while writing its marker starts again in it.

    The refusal names the flags of the command that writes it: `--resume` only where the command has it
    (`resumable`), `--force` always.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a directory")
    if out.exists() and any(not is_unfinished_write(p) for p in out.iterdir()) and not (force or resume):
        hint = "pass --resume to continue it or --force to start anew" if resumable else "pass --force to overwrite it"
        raise FileExistsError(f"output directory {out} already holds results; {hint}")
    out.mkdir(parents=True, exist_ok=True)
    return out


RESULT_TABLES = ("results.parquet", "results.csv", "results.csv.gz")  # a results directory's table, first found


def result_table_path(directory: Path) -> Path | None:
    """The results table of a directory (`RESULT_TABLES`, in that order), or None."""
    for name in RESULT_TABLES:
        if (Path(directory) / name).is_file():
            return Path(directory) / name
    return None


def read_result_table(directory: Path, columns: Any = None) -> pd.DataFrame:
    """A directory's results table; `columns` as pandas' `usecols` (a callable or list) for the CSV forms."""
    path = result_table_path(directory)
    if path is None:
        raise FileNotFoundError(f"{directory} holds no results table ({', '.join(RESULT_TABLES)})")
    if path.suffix == ".parquet":
        table = pd.read_parquet(path)
        keep = [c for c in table.columns if columns is None or (columns(c) if callable(columns) else c in columns)]
        return table[keep]
    return pd.read_csv(path, usecols=columns)


def thin_iterations(table: pd.DataFrame, points: int) -> pd.DataFrame:
    """Each run's rows at `points` iterations at most, spread evenly, its last iteration always kept.

    Keeps the values of the rows it keeps: the final measures a report reads are the last iteration's.
    """
    check_int("points", points, minimum=2)
    last = int(table["iteration"].max())
    kept = np.unique(np.rint(np.linspace(1, last, min(points, last))).astype(int))
    return table[table["iteration"].isin(kept)].reset_index(drop=True)


def compact_results(source: Path, dest: Path, *, points: int = 100, force: bool = False) -> list[Path]:
    """Every results directory under `source` (a table with `config.json` beside it) copied under `dest`.

    Each keeps its relative path, `config.json` and `chosen_lr.csv`, and its table as `results.csv.gz`
    thinned to `points` iterations per run (`thin_iterations`); an MRP directory (`mrp.csv`) is copied
    whole.  What a report needs, small enough to commit; checkpoints and figures are left out.
    """
    source, dest = Path(source), Path(dest)
    dirs = sorted({p.parent for name in (*RESULT_TABLES, "mrp.csv") for p in source.rglob(name)
                   if (p.parent / "config.json").is_file()})  # fmt: skip
    if not dirs:
        raise ValueError(f"no results under {source}: expected a results table or mrp.csv with a config.json beside it")
    prepare_out_dir(dest, force=force)
    written = []
    for directory in dirs:
        target = dest / directory.relative_to(source)
        for name in ("config.json", "chosen_lr.csv", "mrp.csv"):
            if (directory / name).is_file():
                atomic_write_bytes(target / name, (directory / name).read_bytes())
        if result_table_path(directory) is not None:
            atomic_write_table(target / "results.csv.gz", thin_iterations(read_result_table(directory), points))
        written.append(target)
    return written
