"""Roll a learned model (or the true dynamics) out from Cartesian initial states on a time grid.

Shared by training (short windows, fixed-step RK4 or dopri5, differentiable) and evaluation (long
rollouts, dopri5 in float64 with an RK4 fallback).
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from mdann.errors import ConfigurationError
from mdann.simulate import solve_on_grid

SCAN_LIMIT = 1024  # fixed RK4 steps up to which a solve is a plain scan (every stage kept for the backward pass)

_RK4_TABLEAU = diffrax.ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    b_error=np.array([1 / 6 - 1.0, 1 / 3, 1 / 3, 1 / 6]),  # against Euler; unused at fixed steps
    c=np.array([0.5, 0.5, 1.0]),
)


class ClassicalRK4(diffrax.AbstractERK):
    """The classical 4th-order Runge–Kutta method (the anchors' training integrator), expressed as a
    Diffrax Butcher tableau. Meant for fixed steps (``diffrax.StepTo``)."""

    tableau: ClassVar[diffrax.ButcherTableau] = _RK4_TABLEAU
    interpolation_cls: ClassVar[Callable[..., diffrax.ThirdOrderHermitePolynomialInterpolation]] = (
        diffrax.ThirdOrderHermitePolynomialInterpolation.from_k
    )

    def order(self, terms):
        return 4


@dataclasses.dataclass(frozen=True)
class Integrator(abc.ABC):
    """How a model is integrated over a time grid: an abstract base, like the KKT solvers, with
    fixed-step :class:`RK4`, the per-window RK4 schedule :class:`PerWindowRK4` and the adaptive
    explicit tableaus :class:`Dopri5`, :class:`Tsit5`, :class:`Bosh3`, :class:`Dopri8`.

    ``groups`` (where a kind has it) applies to a batch integrated with shared steps
    (:func:`rollout_batch`): the batch is solved as that many consecutive groups, so that the caller,
    by ordering the batch from easy to hard, keeps a few hard members from setting the step size of
    all the others. Every integrator is a frozen dataclass: hashable (compiled programs are keyed by
    it) and written to JSON and back without loss (:meth:`to_json`, :meth:`from_json`)."""

    method: ClassVar[str]  # its name in JSON records, --integrator and describe()
    adaptive: ClassVar[bool] = False  # steps chosen by error control
    per_window: ClassVar[bool] = False  # substeps chosen per training window

    def __post_init__(self) -> None:
        self._check()

    def _check(self) -> None:
        """Raise :class:`ConfigurationError` for fields out of range."""

    @abc.abstractmethod
    def describe(self) -> str:
        """One line for logs, run summaries and reports (``"rk4 ×2 substeps"``)."""

    @abc.abstractmethod
    def _solve(self, model: Any, z0: Any, ts: Array, norm: Any) -> tuple[Any, Array, Array]:
        """The states on ``ts`` from ``z0``, whether the solver succeeded, and its step count."""

    def group_count(self, batch: int) -> int:
        """Groups a shared-step batch of ``batch`` members is solved in: 1 unless the kind groups."""
        return 1

    def to_json(self) -> dict[str, Any]:
        """``{"method": ..., **fields}``, what :meth:`from_json` reads back."""
        return {"method": self.method, **dataclasses.asdict(self)}

    @staticmethod
    def from_json(record: dict[str, Any]) -> Integrator:
        """The integrator of a :meth:`to_json` record, or of the flat record of one class that
        earlier versions wrote (``method``, ``substeps``, ``rtol``, ``atol``, ``max_steps``,
        ``groups``, ``window_tolerance`` all present; those that do not apply are dropped)."""
        record = dict(record)
        method = record.pop("method", None)
        if method == "rk4" and record.get("window_tolerance") is not None:
            kind: type[Integrator] = PerWindowRK4
        elif method in INTEGRATORS:
            kind = INTEGRATORS[method]
        else:
            raise ConfigurationError(f"unknown integrator {method!r}; choose one of {', '.join(METHODS)}")
        names = {field.name for field in dataclasses.fields(kind)}
        return kind(**{name: value for name, value in record.items() if name in names})


def _positive_integer(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigurationError(f"{name} must be a positive integer, got {value!r}")


@dataclasses.dataclass(frozen=True)
class RK4(Integrator):
    """Classical RK4 with ``substeps`` equal steps per grid interval (the steps land exactly on the
    grid); up to :data:`SCAN_LIMIT` steps a ``lax.scan`` whose reverse pass keeps every stage."""

    substeps: int = 1
    method: ClassVar[str] = "rk4"

    def _check(self) -> None:
        _positive_integer("substeps", self.substeps)

    def describe(self) -> str:
        return f"rk4 ×{self.substeps} substeps"

    def _solve(self, model, z0, ts, norm):
        steps = self.substeps * (ts.shape[0] - 1)
        if steps <= SCAN_LIMIT:
            return _fixed_step_solve(model, z0, ts, self.substeps), jnp.asarray(True), jnp.asarray(steps)
        fine = jnp.linspace(ts[0], ts[-1], steps + 1)
        adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=steps)  # every step kept: 6-7 % faster training steps
        ys, result, num_steps = solve_on_grid(model, None, z0, ts, ClassicalRK4(), diffrax.StepTo(ts=fine), steps, None, adjoint=adjoint)
        return ys, result == diffrax.RESULTS.successful, num_steps


@dataclasses.dataclass(frozen=True)
class PerWindowRK4(Integrator):
    """A per-window RK4 schedule: each training window gets the fewest substeps among
    ``1, 2, 4, …, substeps`` for which the *true* dynamics reach a window loss of at most
    ``window_tolerance`` (computed once per dataset), and each group of a sorted batch takes the
    count of its hardest window (:func:`substep_levels`). Training is then a scan of fixed steps:
    no rejected steps, no recomputation in the backward pass, and a cost that does not grow as the
    model learns a stiff system. It integrates sorted batches only (:func:`rollout_batch` with
    ``levels``)."""

    substeps: int = 32
    window_tolerance: float = 1e-7
    groups: int = 1
    method: ClassVar[str] = "rk4-per-window"
    per_window: ClassVar[bool] = True

    def _check(self) -> None:
        _positive_integer("substeps", self.substeps)
        _positive_integer("groups", self.groups)
        if not (self.window_tolerance > 0 and np.isfinite(self.window_tolerance)):
            raise ConfigurationError(f"window_tolerance must be positive and finite, got {self.window_tolerance!r}")
        if self.substeps & (self.substeps - 1):
            raise ConfigurationError(f"a per-window schedule needs a power of two as its largest substep count, got {self.substeps}")

    @property
    def substep_choices(self) -> tuple[int, ...]:
        """The substep counts the schedule chooses from: ``1, 2, 4, …, substeps``."""
        return tuple(2**k for k in range(self.substeps.bit_length()))

    def with_substeps(self, substeps: int) -> RK4:
        """Plain fixed-step RK4 with ``substeps`` substeps (one level of the schedule)."""
        return RK4(substeps)

    def describe(self) -> str:
        return (f"rk4 with 1-{self.substeps} substeps per window (true-dynamics window loss <= {self.window_tolerance:g}), "
                f"batch in {self.groups} groups by difficulty")

    def group_count(self, batch: int) -> int:
        return _largest_divisor(batch, self.groups)

    def to_json(self) -> dict[str, Any]:
        return {**super().to_json(), "method": "rk4"}  # read back by its window_tolerance, as earlier versions wrote it

    def _solve(self, model, z0, ts, norm):
        raise ConfigurationError("a per-window substep schedule integrates a sorted batch: use rollout_batch with levels")


def _largest_divisor(batch: int, groups: int) -> int:
    """The largest divisor of ``batch`` up to ``groups``: equal groups share one compiled solve."""
    return max(g for g in range(1, min(groups, batch) + 1) if batch % g == 0)


@dataclasses.dataclass(frozen=True)
class AdaptiveIntegrator(Integrator):
    """An adaptive explicit Runge–Kutta tableau under a PID step-size controller at ``rtol`` /
    ``atol``, at most ``max_steps`` steps; a batch in ``groups`` gives each group its own step
    sequence (the max-norm over the group's members)."""

    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 16_384
    groups: int = 1
    adaptive: ClassVar[bool] = True
    solver: ClassVar[Callable[[], diffrax.AbstractAdaptiveSolver]]

    def _check(self) -> None:
        if not (self.rtol > 0 and self.atol > 0):
            raise ConfigurationError("integrator tolerances must be positive")
        _positive_integer("max_steps", self.max_steps)
        _positive_integer("groups", self.groups)

    def describe(self) -> str:
        grouping = f", batch in {self.groups} groups by difficulty" if self.groups > 1 else ""
        return f"{self.method} rtol {self.rtol:g} atol {self.atol:g}{grouping}"

    def group_count(self, batch: int) -> int:
        return _largest_divisor(batch, self.groups)

    def _solve(self, model, z0, ts, norm):
        controller = diffrax.PIDController(rtol=self.rtol, atol=self.atol, **({} if norm is None else {"norm": norm}))
        ys, result, num_steps = solve_on_grid(model, None, z0, ts, type(self).solver(), controller, self.max_steps, None)
        return ys, result == diffrax.RESULTS.successful, num_steps


@dataclasses.dataclass(frozen=True)
class Dopri5(AdaptiveIntegrator):
    """Dormand–Prince 5(4): the protocol's evaluation solver and the adaptive training default."""

    method: ClassVar[str] = "dopri5"
    solver: ClassVar[Callable[[], diffrax.AbstractAdaptiveSolver]] = diffrax.Dopri5


@dataclasses.dataclass(frozen=True)
class Tsit5(AdaptiveIntegrator):
    """Tsitouras 5(4)."""

    method: ClassVar[str] = "tsit5"
    solver: ClassVar[Callable[[], diffrax.AbstractAdaptiveSolver]] = diffrax.Tsit5


@dataclasses.dataclass(frozen=True)
class Bosh3(AdaptiveIntegrator):
    """Bogacki–Shampine 3(2)."""

    method: ClassVar[str] = "bosh3"
    solver: ClassVar[Callable[[], diffrax.AbstractAdaptiveSolver]] = diffrax.Bosh3


@dataclasses.dataclass(frozen=True)
class Dopri8(AdaptiveIntegrator):
    """Dormand–Prince 8(7)."""

    method: ClassVar[str] = "dopri8"
    solver: ClassVar[Callable[[], diffrax.AbstractAdaptiveSolver]] = diffrax.Dopri8


INTEGRATORS: dict[str, type[Integrator]] = {kind.method: kind for kind in (RK4, PerWindowRK4, Dopri5, Tsit5, Bosh3, Dopri8)}
METHODS = tuple(INTEGRATORS)


def make_integrator(method: str, **options: Any) -> Integrator:
    """The integrator named ``method`` (:data:`METHODS`) with ``options`` as its fields."""
    if method not in INTEGRATORS:
        raise ConfigurationError(f"unknown integrator {method!r}; choose one of {', '.join(METHODS)}")
    return INTEGRATORS[method](**options)


def substep_levels(required: Array | np.ndarray, groups: int) -> np.ndarray:
    """Per group of a batch sorted from easy to hard, the index into :attr:`Integrator.substep_choices`
    of its hardest window: ``required`` holds each window's own index, ``(batch,)`` or, for several
    seeds at once, ``(seeds, batch)`` (then the hardest over seeds, one schedule for all)."""
    required = np.asarray(required)
    per_group = required.reshape(required.shape[:-1] + (groups, -1)).max(axis=-1)
    return per_group if per_group.ndim == 1 else per_group.max(axis=0)


def _max_norm(y: Any) -> Array:
    """Largest absolute entry: under a shared step sequence, every batch member meets the tolerance."""
    return jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in jax.tree_util.tree_leaves(y)]))


def rollout(
    model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, *, norm: Any = None
) -> tuple[Array, Array, Array]:
    """Integrate ``model`` from ``(q0, v0)``; returns ``(q, v)`` on ``ts`` (``(T, bodies, dim)`` each)
    and whether the solve succeeded. One initial state; batch with ``jax.vmap`` or :func:`rollout_batch`."""
    return _solve(model, q0, v0, ts, integrator, norm)[:3]


def step_counts(model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, *, shared: bool = False) -> Array:
    """Solver steps (accepted and rejected) each member of a batch ``(B, bodies, dim)`` takes alone
    over ``ts``, with the max-norm of a shared-step solve: how hard each member is to integrate.
    With ``shared``, the one step count of the whole batch solved with shared steps (no groups)."""
    solve = lambda a, b: _solve(_BatchedModel(model), a, b, ts, integrator, _max_norm)[3]  # noqa: E731
    if shared:
        return solve(q0, v0)
    return jax.vmap(lambda a, b: solve(a[None], b[None]))(q0, v0)


def _fixed_step_solve(model: Any, z0: Any, ts: Array, substeps: int) -> Any:
    """Classical RK4 with ``substeps`` equal steps per interval of ``ts``, as a ``lax.scan`` of
    Diffrax solver steps: reverse-mode differentiation stores every stage instead of recomputing the
    steps as a checkpointed solver loop does; for the few steps of a training window memory is cheap."""
    solver, terms = ClassicalRK4(), diffrax.ODETerm(model)
    fractions = jnp.arange(substeps + 1, dtype=ts.dtype) / substeps
    nodes = ts[:-1, None] + jnp.diff(ts)[:, None] * fractions[None, :]  # (intervals, substeps + 1)
    nodes = nodes.at[:, -1].set(ts[1:])  # every interval ends exactly on the grid
    starts, ends = nodes[:, :-1], nodes[:, 1:]
    state = solver.init(terms, ts[0], nodes[0, 1], z0, None)

    def substep(z, times):
        z_next, _, _, _, _ = solver.step(terms, times[0], times[1], z, None, state, made_jump=False)
        return z_next, None

    def interval(z, times):
        z_next, _ = jax.lax.scan(substep, z, times)
        return z_next, z_next

    _, saved = jax.lax.scan(interval, z0, (starts, ends))
    return jax.tree_util.tree_map(lambda first, rest: jnp.concatenate([first[None], rest]), z0, saved)


def _solve(model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, norm: Any):
    """:func:`rollout`, also returning the number of solver steps."""
    ys, solved, num_steps = integrator._solve(model, model.encode(q0, v0), ts, norm)
    q, v = jax.vmap(lambda *z: model.decode(z))(*ys)
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(v))
    return q, v, solved & finite, num_steps


def rollout_batch(
    model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, *, shared_steps: bool = True, levels: Array | None = None
) -> tuple[Array, Array, Array]:
    """:func:`rollout` for a batch of initial states ``(B, bodies, dim)``; returns ``(B, T, ...)``.

    With ``shared_steps`` the batch is integrated as one ODE over the stacked state: fixed-step RK4
    does exactly the arithmetic of separate solves, and adaptive dopri5 takes one step sequence
    controlled by the worst member (max-norm), so each member meets the tolerance or better. For
    short training windows this is 2–4× faster than separate solves (one solver loop instead of ``B``
    masked ones; benchmarks/RESULTS.md). With ``integrator.groups > 1`` dopri5 takes one such step
    sequence per group of consecutive members (:meth:`Integrator.group_count` equal groups, solved
    one after another by ``lax.map``): order the batch by difficulty to benefit. A per-window RK4
    schedule (:attr:`Integrator.per_window`) needs ``levels``, the substep level of each group
    (:func:`substep_levels`); each group is then solved with its own fixed substeps. Long rollouts,
    where members' hard stretches do not line up, should use ``shared_steps=False``: one step-size
    controller per member (``vmap``).
    """
    if not shared_steps:
        return jax.vmap(lambda a, b: rollout(model, a, b, ts, integrator))(q0, v0)
    batch = q0.shape[0]
    groups = integrator.group_count(batch)
    if integrator.per_window and levels is None:
        raise ConfigurationError("a per-window substep schedule needs the substep level of each group (levels)")

    def solve_with(chosen: Integrator):
        def solve(states):
            q, v, ok = rollout(_BatchedModel(model), states[0], states[1], ts, chosen, norm=_max_norm)
            return jnp.swapaxes(q, 0, 1), jnp.swapaxes(v, 0, 1), jnp.broadcast_to(ok, states[0].shape[:1])

        return solve

    if integrator.per_window:
        branches = [solve_with(integrator.with_substeps(k)) for k in integrator.substep_choices]
        solve = lambda item: jax.lax.switch(item[0], branches, item[1])  # noqa: E731
    else:
        solve = solve_with(integrator)
    if groups == 1:
        return solve((jnp.asarray(levels)[0], (q0, v0))) if integrator.per_window else solve((q0, v0))
    split = lambda x: x.reshape((groups, batch // groups) + x.shape[1:])  # noqa: E731
    states = (split(q0), split(v0))
    q, v, ok = jax.lax.map(solve, (jnp.asarray(levels), states) if integrator.per_window else states)
    return q.reshape((batch,) + q.shape[2:]), v.reshape((batch,) + v.shape[2:]), ok.reshape(batch)


class _BatchedModel(eqx.Module):
    """A model over a stacked batch of states: ``vmap`` of encode, vector field and decode."""

    model: Any

    def encode(self, q, v):
        return jax.vmap(self.model.encode)(q, v)

    def decode(self, z):
        return jax.vmap(lambda *zi: self.model.decode(zi))(*z)

    def __call__(self, t, z, args=None):
        return jax.vmap(lambda *zi: self.model.vector_field(t, zi))(*z)
