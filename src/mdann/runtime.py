"""Process-wide JAX settings for entry points (the CLI, the test suite, benchmarks).

``import mdann`` changes nothing global; an entry point calls :func:`configure` once at start-up.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENVIRONMENT_VARIABLE = "MDANN_COMPILATION_CACHE"


def compilation_cache_dir() -> Path | None:
    """Where compiled XLA programs are kept between runs: ``$MDANN_COMPILATION_CACHE`` if set
    (``off`` disables), else ``$XDG_CACHE_HOME/mdann/jax`` or ``~/.cache/mdann/jax``."""
    setting = os.environ.get(CACHE_ENVIRONMENT_VARIABLE)
    if setting is not None:
        return None if setting.strip().lower() in ("", "0", "off", "false", "no") else Path(setting).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mdann" / "jax"


def configure(*, float64: bool = True, persistent_cache: bool = True) -> None:
    """Turn on float64 and JAX's persistent compilation cache, so repeated runs skip recompiling."""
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
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def interrupt_on_termination() -> None:
    """Treat SIGTERM (``kill``, a batch scheduler's stop) like Ctrl-C, and restore Ctrl-C in a
    process started in the background (where shells ignore SIGINT): a training then writes its
    checkpoint before it exits."""
    import signal

    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
