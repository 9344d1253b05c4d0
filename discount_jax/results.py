"""Writing results: tidy tables, resolved configuration and versions, atomically, never over old results."""

from __future__ import annotations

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
        if os.path.exists(tmp):
            os.unlink(tmp)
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


def atomic_write_table(path: Path, table: pd.DataFrame) -> None:
    """CSV for `.csv`, Parquet for `.parquet` (needs pyarrow)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import io

        buffer = io.BytesIO()
        table.to_parquet(buffer, index=False)
        atomic_write_bytes(path, buffer.getvalue())
    elif path.suffix == ".csv":
        atomic_write_bytes(path, table.to_csv(index=False).encode())
    else:
        raise ValueError(f"unknown table format {path.suffix!r} for {path}; allowed: .csv, .parquet")


def prepare_out_dir(out: Path, *, force: bool = False, resume: bool = False) -> Path:
    """Creates `out`, refusing an existing non-empty directory unless `force` or `resume`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not (force or resume):
        raise FileExistsError(
            f"output directory {out} already holds results; pass --resume to continue it or --force to overwrite"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out
