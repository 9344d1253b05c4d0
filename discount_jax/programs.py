"""A program of runs on the devices (a sweep's stage, `dj.run`'s seeds): its inputs sharded over the run axis,
compiled once per shape.

The run axis is sharded over all devices (`jax.sharding`), padded to a multiple of the device count with
copies of run 0 whose results are dropped.  A stage's program is `vmap` of the trainer over its runs,
compiled ahead for a chunk of iterations and cached per (static config, chunk, padded run count, device
count), so that stages of equal shapes (a search and a final stage of equal run counts, or a resumed stage)
share one compilation.  On MuJoCo Warp a program is sized for its runs and runs on one device
(`program_static`).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from discount_jax import config as cfg
from discount_jax import interrupts
from discount_jax.progress import compiling, say
from discount_jax.train import make_trainer

PROGRAMS: dict = {}  # (static, chunk, padded runs, devices) -> (init, step, compiled step)


def mesh() -> Mesh:
    """Every device, along one axis: the runs."""
    return Mesh(np.asarray(jax.devices()), ("runs",))


def shard(tree, devices: Mesh):
    """Host arrays with a leading run axis -> global arrays sharded over the run axis."""
    sharding = NamedSharding(devices, PartitionSpec("runs"))

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def fetch(tree):
    """Global arrays -> host arrays, gathered from every process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def pad_runs(tree, n_devices: int):
    """Pads the run axis to a multiple of the device count with copies of run 0."""
    n = len(np.asarray(jax.tree.leaves(tree)[0]))
    extra = (-n) % n_devices
    if not extra:
        return tree
    return jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[:1], extra, 0)]), tree)


def program(static: cfg.StaticConfig, chunk: int, hp, keys, *, name: str = "stage", n_runs: int | None = None,
            show: bool = True, sized: bool = False):  # fmt: skip
    """The jitted init and the compiled chunk program, cached (`PROGRAMS`); returns them and the compile time.

    The compile time is 0 when cached.  The compile runs in a worker thread (`interrupts.in_thread`), so that
    a signal stops the sweep during it, and is announced with its size, its elapsed time while it runs and then
    its time (`progress.compiling`; `show=False`: nothing is said).  `sized`: on warp, `static` is sized for
    its runs already (`program_static`).
    """
    n_padded = int(keys.shape[0])
    static = program_static(static, n_padded, len(jax.devices()), sized=sized)
    cache_key = (static, chunk, n_padded, len(jax.devices()))
    size = f"{n_runs or n_padded} runs x {static.num_iterations} iterations (chunks of {chunk}), {static.task}"
    if cache_key in PROGRAMS:
        init, step, compiled = PROGRAMS[cache_key]
        if show:
            say(f"{name}: {size}, on the program compiled for an earlier stage of the same shapes")
        return init, step, compiled, 0.0
    trainer = make_trainer(static)
    # Every leaf of the inputs, state and metrics has the run axis first: shard it, so the
    # state a chunk returns has exactly the shardings the next chunk was compiled for.
    runs = NamedSharding(mesh(), PartitionSpec("runs"))
    init = jax.jit(jax.vmap(trainer.init), in_shardings=(runs, runs), out_shardings=runs)
    donate = (0,) if jax.default_backend() != "cpu" else ()
    step = jax.jit(
        jax.vmap(lambda s, h: trainer.run_iterations(s, h, chunk)),
        in_shardings=(runs, runs), out_shardings=runs, donate_argnums=donate,
    )  # fmt: skip
    start = time.perf_counter()
    with compiling(f"compiling {name}: {size}, on {len(jax.devices())} {jax.default_backend()} device(s)...", name,
                   show=show):  # fmt: skip
        compiled = interrupts.in_thread(lambda: step.lower(init(hp, keys), hp).compile())  # traced there too
    compile_s = time.perf_counter() - start
    PROGRAMS[cache_key] = (init, step, compiled)
    return init, step, compiled, compile_s


def program_static(static: cfg.StaticConfig, runs: int, devices: int, *, sized: bool = False) -> cfg.StaticConfig:
    """The program's static config for `runs` (padded) runs on `devices` devices: on warp, sized for them
    (`sized`: it is already, as its caller chose; a size that the runs exceed is refused while tracing).

    Warp's contact buffer is one array that every world of the program shares, so its runs cannot be
    sharded over devices (each device would need a buffer of its own): warp programs run on one device.
    """
    if static.env.mjx_impl != "warp":
        return static
    check_warp_devices(devices)
    return static if sized else dataclasses.replace(static, warp_runs=runs)


def check_warp_devices(devices: int) -> None:
    """A warp sweep's programs need one device (see `program_static`)."""
    if devices > 1:
        raise ValueError(f"mjx_impl='warp' sweeps run on one device (its contact buffer is shared by all the "
                         f"program's worlds, so its runs cannot be sharded); this process sees {devices}")  # fmt: skip
