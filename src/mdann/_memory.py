"""Memory estimates checked before anything large is allocated.

A command that would need more memory than the machine can give is refused with one line, before it
starts, instead of growing until the kernel's out-of-memory killer ends it (and perhaps other
processes) without a word. The limit is half of the memory available when the command starts, or
what ``--max-memory`` / ``$MDANN_MAX_MEMORY`` set (``8G``, ``500M``, a number of bytes; ``off`` for none).
"""

from __future__ import annotations

import os
import re

from mdann.errors import ConfigurationError

MEMORY_ENVIRONMENT_VARIABLE = "MDANN_MAX_MEMORY"
DEFAULT_FRACTION = 0.5
_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def parse_size(text: str) -> int | None:
    """``"8G"`` -> 8 GiB in bytes (K, M, G, T are powers of 1024; a trailing ``B`` or ``iB`` is
    allowed); ``"off"`` -> None (no limit)."""
    cleaned = text.strip().upper()
    if cleaned in ("OFF", "NONE", "0"):
        return None
    match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)(?:I?B)?", cleaned)
    if not match or float(match.group(1)) <= 0:
        raise ConfigurationError(f"memory size {text!r} is not a size such as 8G, 500M or a number of bytes (or off)")
    return int(float(match.group(1)) * _UNITS[match.group(2)])


def available_bytes() -> int | None:
    """Memory available to new allocations now (Linux ``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_limit(override: str | None = None) -> int | None:
    """The limit in bytes: ``override`` (a ``--max-memory`` value), else ``$MDANN_MAX_MEMORY``, else
    half of the memory available now; None for no limit."""
    setting = override if override is not None else os.environ.get(MEMORY_ENVIRONMENT_VARIABLE)
    if setting is not None:
        return parse_size(setting)
    available = available_bytes()
    return None if available is None else int(DEFAULT_FRACTION * available)


def human(size: float) -> str:
    """``1.5e9`` -> ``"1.4 GiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if size < 1024 or unit == "TiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")


def require_memory(what: str, estimate: float, override: str | None = None) -> None:
    """Refuse ``what`` (e.g. ``"the dataset"``) when its ``estimate`` in bytes exceeds the limit."""
    limit = memory_limit(override)
    if limit is not None and estimate > limit:
        source = "--max-memory" if override is not None else (
            f"${MEMORY_ENVIRONMENT_VARIABLE}" if os.environ.get(MEMORY_ENVIRONMENT_VARIABLE) else "half the memory available now")
        raise ConfigurationError(
            f"{what} would need about {human(estimate)}, more than the {human(limit)} allowed ({source}); "
            f"ask for less, or raise the limit with --max-memory SIZE (or ${MEMORY_ENVIRONMENT_VARIABLE})"
        )
