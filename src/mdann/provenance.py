"""Where a result came from: the versions of mdann and its numerical stack, and the git commit of
mdann's own source. Recorded in every dataset sidecar, results.json and each sitting of a
reproduction, so that a number can be traced to the code that produced it."""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path


@functools.cache
def source_revision() -> str | None:
    """The git commit mdann's own source was loaded from (12 hex digits, ``+modified`` when its files
    differ from that commit), or None when it is not a git checkout (an installed wheel, a copy)."""
    package = Path(__file__).resolve().parent

    def git(*arguments: str) -> str:
        return subprocess.run(["git", "-C", str(package), *arguments], capture_output=True, text=True, timeout=20, check=True).stdout

    try:
        commit = git("rev-parse", "--short=12", "HEAD").strip()
        modified = git("status", "--porcelain", "--untracked-files=no", "--", ".").strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+modified" if modified else "") if commit else None


SIMD_FEATURES = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "neon", "asimd", "sve")
"""The vector instruction sets recorded of a machine: XLA compiles its CPU code for those present, so
two processors can round the same computation differently."""


def machine() -> dict[str, str | list[str] | None]:
    """The platform, the processor's model and its vector instruction sets (from ``/proc/cpuinfo``
    where there is one; ``None`` elsewhere)."""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {"platform": platform.platform(), "processor": platform.machine(), "cpu": platform.processor() or None, "simd": None}
    fields = dict(line.split(":", 1) for line in cpuinfo.splitlines() if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    return {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu": fields.get("model name") or fields.get("CPU part"),
        "simd": [feature for feature in SIMD_FEATURES if feature in flags],
    }


def versions() -> dict[str, str | None]:
    """mdann's version and commit, and the versions of JAX, Equinox, Diffrax, NumPy and Python
    (imports JAX, Equinox and Diffrax)."""
    import diffrax
    import equinox
    import jax
    import numpy as np

    from mdann._version import __version__

    return {
        "mdann": __version__,
        "mdann_commit": source_revision(),
        "jax": jax.__version__,
        "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else jax.__version__,
        "equinox": equinox.__version__,
        "diffrax": diffrax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


__all__ = ["SIMD_FEATURES", "machine", "source_revision", "versions"]
