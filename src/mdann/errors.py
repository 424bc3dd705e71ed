"""Exceptions that mdann raises for problems a user can fix.

Every error a user may meet derives from :class:`MdannError`; the command-line interface prints such
errors as one line and exits non-zero. Each class also derives from the matching built-in exception, so
``except ValueError`` keeps working in user code.
"""

from __future__ import annotations


class MdannError(Exception):
    """Base class of every error that mdann reports to its user."""


class ConfigurationError(MdannError, ValueError):
    """A parameter, name, shape or option is invalid (unknown system, negative mass, dt <= 0, ...)."""


class ConstraintViolationError(MdannError, ValueError):
    """A state does not satisfy the holonomic constraints (or their time derivative) it must satisfy."""


class SimulationError(MdannError, RuntimeError):
    """The integrator gave up: step budget exhausted, step size collapsed, or the state went non-finite.

    ``trajectory`` (index in the batch), ``time`` (last time reached) and ``reason`` are kept for
    callers that re-word the message, for example with the trajectory's index in a whole dataset.
    """

    def __init__(self, message: str, *, trajectory: int | None = None, time: float | None = None, reason: str | None = None):
        super().__init__(message)
        self.trajectory = trajectory
        self.time = time
        self.reason = reason


class TasksFailedError(MdannError, RuntimeError):
    """Some tasks of a reproduction failed; the rest were done and the report written without them.

    ``results`` is what was written (the content of ``results.json``), so that a caller can still show
    the finished cells before it reports the failures.
    """

    def __init__(self, message: str, results: dict):
        super().__init__(message)
        self.results = results


class DatasetError(MdannError, ValueError):
    """A dataset on disk is missing, truncated, corrupt, non-finite or disagrees with its sidecar."""
