"""Process-wide JAX settings for entry points (the CLI, the test suite, benchmarks).

``import mdann`` changes nothing global; an entry point calls :func:`configure` once at start-up.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENVIRONMENT_VARIABLE = "MDANN_COMPILATION_CACHE"

# XLA:CPU hands each dot product to YNNPACK, as by default, but not reductions: XLA's default
# (INDIVIDUAL_DOT,REDUCE) sends the training step's bias-gradient sums to YNNPACK, where they run
# slower than XLA's own loops. Measured in one process on 2 cores: the CLNN training step 103 -> 81 ms,
# MDANN's 479 -> 415 ms (benchmarks/RESULTS.md). A value the user sets in XLA_FLAGS wins.
XLA_CPU_FLAGS = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"}
XLA_CPU_DEFAULTS = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT,LIBRARY_FUSION_TYPE_REDUCE"}


# Set for `mdann reproduce`'s worker processes (before they import Equinox): Diffrax's argument
# checks (`saveat.ts` increasing, ...) then turn a violated check into NaNs instead of a host
# callback. A program with a host callback is never served from JAX's persistent compilation cache
# (the callback's address is part of its key), so without this every worker recompiles every
# training step, evaluation and floor program in every run. mdann passes only grids it built and
# validated, runs every solve with throw=False and checks results and finiteness itself.
# On a GPU (`pip install mdann[cuda]`), each worker allocates device memory as it needs it instead of
# taking 75 % of the device at start-up (JAX's default), so that the workers can share one GPU.
WORKER_ENVIRONMENT = {"EQX_ON_ERROR": "nan", "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}


def compilation_cache_dir() -> Path | None:
    """Where compiled XLA programs are kept between runs: ``$MDANN_COMPILATION_CACHE`` if set
    (``off`` disables), else ``$XDG_CACHE_HOME/mdann/jax`` or ``~/.cache/mdann/jax``."""
    setting = os.environ.get(CACHE_ENVIRONMENT_VARIABLE)
    if setting is not None:
        return None if setting.strip().lower() in ("", "0", "off", "false", "no") else Path(setting).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mdann" / "jax"


def add_xla_flags(flags: dict[str, str] = XLA_CPU_FLAGS) -> None:
    """Append ``flags`` to ``$XLA_FLAGS`` (those not already set there). XLA reads the variable when
    JAX creates its first backend, so this takes effect only before the first computation; it is
    inherited by worker processes."""
    current = os.environ.get("XLA_FLAGS", "")
    added = [f"--{name}={value}" for name, value in flags.items() if f"--{name}" not in current]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([current, *added]).strip()


def configure(*, float64: bool = True, persistent_cache: bool = True) -> None:
    """Set mdann's XLA:CPU flags, turn on float64 and JAX's persistent compilation cache, so
    repeated runs skip recompiling."""
    add_xla_flags()
    import jax

    jax.config.update("jax_enable_x64", float64)
    directory = compilation_cache_dir() if persistent_cache else None
    if directory is None:
        return
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable cache location only costs compile time
    jax.config.update("jax_compilation_cache_dir", str(directory))
    # Every program, however quick to compile: a warm `reproduce all --preset smoke` spends 61 s
    # instead of 72-75 s with a 0.2 s threshold, for a 7.7 MB cache (benchmarks/RESULTS.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def interrupt_on_termination() -> None:
    """Treat SIGTERM (``kill``, a batch scheduler's stop) like Ctrl-C, and restore Ctrl-C in a
    process started in the background (where shells ignore SIGINT): a training then writes its
    checkpoint before it exits."""
    import signal

    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
