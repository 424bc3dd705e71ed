"""What determines a training run (:class:`TrainConfig`), with its defaults defined once: the
command line's options and the report's protocol read them from here. Plain data, no JAX."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from mdann.errors import ConfigurationError

DTYPE_NAMES = ("float32", "float64")
IMPORT_TOLERANCE = 1e-3
"""The largest constraint residual ``|Φ(q)|`` that ``mdann import`` accepts in imported positions (in
the constraints' own units: m² for the built-in systems' squared distances)."""

MAX_FAULTS = 8
"""Non-finite training steps tolerated (each skipped, the learning rate halved) before a run stops.
A run stopped so has failed: it does not resume with the same options."""


def fault_stop_reason(faults: int, last_step: int, lr_scale: float) -> str:
    """Why a run stopped after more than :data:`MAX_FAULTS` non-finite steps: the training's error
    and, read back from its history, the report's status of the run."""
    return (f"training stopped: {faults} non-finite losses or gradients (the last at step {last_step}) although the learning "
            f"rate was lowered to ×{lr_scale:g}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run; recorded in every checkpoint.

    ``seeds > 1`` trains the models of seeds ``seed, seed + 1, ...`` at once, vectorized with
    ``jax.vmap`` (each with its own initialization and batch order, as if trained separately); their
    parameters are stacked along a leading axis.

    ``integrator="auto"`` measures the integrator floor of each candidate (RK4 with 1, 2, 4, 8
    substeps, then dopri5 at rtol 1e-4, 1e-5, 1e-6, cheapest first) and takes the first whose mean
    floor is at most ``floor_target`` and whose worst window is at most ``1000 × floor_target``.
    ``rtol``/``atol`` set the tolerances of ``integrator="dopri5"`` (default 1e-6 / 1e-8).

    ``init`` names a run directory whose trained model (the same method, options and seeds) starts
    this training instead of a fresh initialization, with a fresh optimizer and schedule: a warm
    start, e.g. to continue a model with longer windows or another learning rate.

    ``schedule`` is a curriculum over window lengths in one training, ``((window, batch, steps),
    ...)``: the stages run one after the other with one optimizer state and one learning-rate
    schedule over all ``steps`` (their sum), so a stage of longer windows continues the training,
    not a warm restart. Empty: one stage of ``window`` and ``batch``. The training integrator is
    chosen (its floor measured) on the longest windows.

    ``mass_lr_factor`` gives a constrained model's mass parameters their own learning rate,
    ``mass_lr_factor × lr`` (1: the same as every other parameter, as in the paper protocol).
    """

    model: str
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    steps: int = 8000
    batch: int = 200
    lr: float = 3e-3
    weight_decay: float = 1e-4
    optimizer: str = "adamw"
    clip: float = 1.0
    window: int = 5
    loss_scale: str = "std"
    dtype: str = "float32"
    integrator: str = "auto"
    substeps: int = 1
    rtol: float | None = None
    atol: float | None = None
    floor_target: float = 1e-7
    seed: int = 0
    seeds: int = 1
    checkpoint_every: int = 500
    log_every: int = 10
    init: str | None = None
    schedule: tuple[tuple[int, int, int], ...] = ()
    mass_lr_factor: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "schedule", _stages_from(self.schedule))
        if self.schedule and sum(steps for _, _, steps in self.schedule) != self.steps:
            raise ConfigurationError(
                f"the schedule's stages add up to {sum(s for _, _, s in self.schedule)} steps, not the {self.steps} of --steps"
            )
        fields = {field.name: field.default for field in dataclasses.fields(self)}
        if self.schedule and (self.window, self.batch) != (fields["window"], fields["batch"]):
            raise ConfigurationError("--schedule sets each stage's window and batch; leave --window and --batch at their defaults")
        for name in ("steps", "batch", "window", "substeps", "seeds", "checkpoint_every", "log_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ConfigurationError(f"{name.replace('_', '-')} must be a positive integer, got {value!r}")
        if self.window < 2:
            raise ConfigurationError(f"window must hold at least 2 samples, got {self.window}")
        for name in ("rtol", "atol"):
            if getattr(self, name) is not None and self.integrator != "dopri5":
                raise ConfigurationError(f"--{name} sets the tolerance of --integrator dopri5, not of {self.integrator!r}")
        for name in ("lr", "floor_target", "rtol", "atol", "mass_lr_factor"):
            value = getattr(self, name)
            if value is None and name in ("rtol", "atol"):
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name.replace('_', '-')} must be positive and finite, got {value!r}")
        for name in ("weight_decay", "clip"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name.replace('_', '-')} must be non-negative and finite, got {value!r}")
        choices = {"optimizer": ("adamw", "adam"), "loss_scale": ("std", "none"), "dtype": DTYPE_NAMES, "integrator": ("auto", "rk4", "rk4-per-window", "dopri5")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigurationError(f"{name.replace('_', '-')} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigurationError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.init is not None and not isinstance(self.init, str):
            raise ConfigurationError(f"init must name a run directory, got {self.init!r}")

    def to_json(self) -> dict[str, Any]:
        record = dataclasses.asdict(self)
        record["schedule"] = [list(stage) for stage in self.schedule]
        return record

    def stages(self) -> tuple[Stage, ...]:
        """The training's stages in order (one when there is no schedule)."""
        plan = self.schedule or ((self.window, self.batch, self.steps),)
        stages, first = [], 0
        for window, batch, steps in plan:
            stages.append(Stage(window, batch, first, first + steps))
            first += steps
        return tuple(stages)


@dataclasses.dataclass(frozen=True)
class Stage:
    """Steps ``first <= step < stop`` of a training, on windows of ``window`` samples, ``batch`` a step."""

    window: int
    batch: int
    first: int
    stop: int


def _stages_from(schedule: Any) -> tuple[tuple[int, int, int], ...]:
    """``schedule`` (tuples or JSON lists of ``(window, batch, steps)``) as a tuple of int triples."""
    stages = []
    for stage in schedule or ():
        if (not isinstance(stage, (tuple, list)) or len(stage) != 3
                or any(isinstance(x, bool) or not isinstance(x, int) or x <= 0 for x in stage)):
            raise ConfigurationError(f"a schedule stage is (window, batch, steps), three positive integers; got {stage!r}")
        if stage[0] < 2:
            raise ConfigurationError(f"a schedule stage's window must hold at least 2 samples, got {stage[0]}")
        stages.append(tuple(stage))
    return tuple(stages)


def parse_schedule(text: str) -> tuple[tuple[int, int, int], ...]:
    """``"5x200:2000,50x20:3000"`` -> ``((5, 200, 2000), (50, 20, 3000))``: WINDOWxBATCH:STEPS stages."""
    stages = []
    for item in text.split(","):
        shape, _, steps = item.strip().partition(":")
        window, _, batch = shape.partition("x")
        try:
            stages.append((int(window), int(batch), int(steps)))
        except ValueError:
            raise ConfigurationError(f"malformed schedule stage {item.strip()!r}; write WINDOWxBATCH:STEPS, e.g. 5x200:2000") from None
    return _stages_from(stages)


def short_number(value: float) -> str:
    """``3e-3``, ``1e-4``: a one-digit default as the help and the report write it."""
    return f"{value:.0e}".replace("e-0", "e-").replace("e+0", "e")


def training_defaults() -> dict[str, Any]:
    """Each :class:`TrainConfig` field's default (the command line's and the report's)."""
    return {field.name: field.default for field in dataclasses.fields(TrainConfig) if field.default is not dataclasses.MISSING}
