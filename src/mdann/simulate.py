"""Integrate mechanical systems (or any vector field) on a time grid with Diffrax.

:func:`simulate` is the entry point for a :class:`~mdann.mechanics.AbstractMechanicalSystem`: it
validates its inputs, batches many initial states in one compiled call, and turns solver failure into
a :class:`~mdann.errors.SimulationError` naming the trajectory and the time. :func:`integrate` is the
same machinery for an arbitrary vector field ``f(t, y, args)`` over a PyTree state (learned models).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float

from mdann.catalog import SOLVER_NAMES, require_same_names
from mdann.errors import ConfigurationError, SimulationError
from mdann.mechanics import (
    AbstractKKTSolver,
    AbstractMechanicalSystem,
    Baumgarte,
    accelerations,
    check_consistent_state,
    choose_kkt_solver,
    is_concrete,
)

SOLVERS: dict[str, Callable[[], diffrax.AbstractSolver]] = {
    "dopri8": diffrax.Dopri8,
    "dopri5": diffrax.Dopri5,
    "tsit5": diffrax.Tsit5,
    "bosh3": diffrax.Bosh3,
    "kvaerno5": diffrax.Kvaerno5,
}
"""Solvers selectable by name (the CLI's ``--solver``); any ``diffrax.AbstractSolver`` also works."""
require_same_names("solvers", SOLVERS, SOLVER_NAMES)

GROUND_TRUTH_RTOL = 1e-10
GROUND_TRUTH_ATOL = 1e-12
PAPER_RTOL = 1e-6
PAPER_ATOL = 1e-9


def make_solver(solver: str | diffrax.AbstractSolver | None) -> diffrax.AbstractSolver:
    """Resolve a solver name (``"dopri8"``, ``"dopri5"``, ...) or pass a Diffrax solver through."""
    if solver is None:
        return diffrax.Dopri8()
    if isinstance(solver, diffrax.AbstractSolver):
        return solver
    if isinstance(solver, str) and solver.lower() in SOLVERS:
        return SOLVERS[solver.lower()]()
    raise ConfigurationError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")


@dataclasses.dataclass(frozen=True)
class Solution:
    """A simulated trajectory, or a batch of them.

    ``q`` and ``v`` have shape ``(T, bodies, dim)`` for one initial state and ``(B, T, bodies, dim)``
    for a batch; ``num_steps`` counts accepted and rejected solver steps per trajectory; ``kkt`` is the
    KKT solver that was used (it records the independent rows chosen for a redundant set).
    """

    t: Float[Array, " T"]
    q: Array
    v: Array
    num_steps: Array
    kkt: AbstractKKTSolver
    result: Any = dataclasses.field(repr=False, default=None)
    event_time: float | None = None


def validate_time_grid(ts: ArrayLike) -> Array:
    """A float64-capable 1-D, finite, strictly increasing grid with at least two points, or an error."""
    grid = np.asarray(ts, dtype=np.float64)
    if grid.ndim != 1 or grid.size < 2:
        raise ConfigurationError(f"the time grid must be 1-D with at least 2 points, got shape {grid.shape}")
    if not np.all(np.isfinite(grid)):
        raise ConfigurationError("the time grid has non-finite values")
    steps = np.diff(grid)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0])
        raise ConfigurationError(
            f"the time grid must be strictly increasing; ts[{k}] = {grid[k]:g} is followed by ts[{k + 1}] = {grid[k + 1]:g}"
        )
    return jnp.asarray(grid)


def require_float64(what: str) -> None:
    """Raise unless JAX's 64-bit mode is on: ground truth and evaluation are float64 by design."""
    if not jax.config.read("jax_enable_x64"):
        raise ConfigurationError(
            f"{what} runs in float64; enable it first with jax.config.update('jax_enable_x64', True) "
            "(the mdann command line and test suite do this at start-up)"
        )


def _controller(rtol: float, atol: float, solver: diffrax.AbstractSolver):
    if rtol <= 0 or atol <= 0 or not np.isfinite(rtol) or not np.isfinite(atol):
        raise ConfigurationError(f"tolerances must be positive and finite, got rtol={rtol}, atol={atol}")
    if isinstance(solver, diffrax.AbstractAdaptiveSolver):
        return diffrax.PIDController(rtol=rtol, atol=atol)
    return diffrax.ConstantStepSize()


def solve_on_grid(
    field: Callable[[Array, Any, Any], Any],
    args: Any,
    y0: Any,
    ts: Array,
    solver: diffrax.AbstractSolver,
    controller: diffrax.AbstractStepSizeController,
    max_steps: int,
    dt0: float | None,
    event: Callable[[Array, Any, Any], Array] | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
):
    """One Diffrax solve of ``dy/dt = field(t, y, args)`` saved on ``ts``; returns ``(ys, result,
    num_steps)`` and never throws (the caller inspects ``result``).

    With ``event(t, y, args)`` (a real function), the solve stops where it changes sign (located by
    Newton's method) and the state at that time is saved right after the grid samples before it
    (the remaining entries of ``ys`` are ``inf``); the saved times are then returned as a fourth value."""
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=dt0,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(ts=ts, t1=event is not None),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        event=None if event is None else diffrax.Event(
            lambda t, y, args, **kwargs: event(t, y, args), optx.Newton(rtol=1e-14, atol=1e-14)
        ),
    )
    if event is None:
        return sol.ys, sol.result, sol.stats["num_steps"]
    return sol.ys, sol.result, sol.stats["num_steps"], sol.ts


def _mechanical_field(t, y, args):
    system, kkt, stabilization = args
    q, v = y
    return v, accelerations(system, q, v, t, kkt=kkt, stabilization=stabilization)


@eqx.filter_jit
def _simulate_batch(system, kkt, stabilization, q0, v0, ts, solver, controller, max_steps, dt0):
    def one(q_init, v_init):
        return solve_on_grid(
            _mechanical_field, (system, kkt, stabilization), (q_init, v_init), ts, solver, controller, max_steps, dt0
        )

    return jax.vmap(one)(q0, v0)


@eqx.filter_jit
def _simulate_until_event(system, kkt, stabilization, q0, v0, ts, solver, controller, max_steps, dt0, event):
    def condition(t, y, args):
        return event(y[0], y[1], t)

    return solve_on_grid(
        _mechanical_field, (system, kkt, stabilization), (q0, v0), ts, solver, controller, max_steps, dt0, condition
    )


def _truncate_at_event(saved_times: Array, ys) -> tuple[Array, Array, Array]:
    """The saved samples up to the event: the grid before it, then the state at the event."""
    count = int(np.sum(np.isfinite(np.asarray(saved_times))))
    q, v = ys
    return saved_times[:count], q[:count], v[:count]


def _validate_states(system: AbstractMechanicalSystem, q0: Array, v0: Array) -> None:
    if q0.shape != v0.shape:
        raise ConfigurationError(f"q0 and v0 must have the same shape, got {q0.shape} and {v0.shape}")
    if q0.ndim not in (2, 3):
        raise ConfigurationError(
            f"initial states must have shape (bodies, dim) or (batch, bodies, dim), got {q0.shape}"
        )
    bodies, dim = q0.shape[-2:]
    mass = system.mass
    expected = f"{mass.shape[0]} bodies" if mass.ndim == 1 else f"bodies * dim = {mass.shape[0]}"
    if (mass.ndim == 1 and bodies != mass.shape[0]) or (mass.ndim == 2 and bodies * dim != mass.shape[0]):
        raise ConfigurationError(f"initial states of shape {q0.shape} do not match the system's {expected}")
    if is_concrete(q0, v0) and not (np.all(np.isfinite(np.asarray(q0))) and np.all(np.isfinite(np.asarray(v0)))):
        raise ConfigurationError("initial states contain NaN or infinity")


def _raise_on_failure(result, ys, ts: Array, max_steps: int) -> None:
    failed = ~np.asarray(result == diffrax.RESULTS.successful).reshape(-1)
    q, v = np.asarray(ys[0]), np.asarray(ys[1])
    finite = np.isfinite(q).all(axis=(-2, -1)) & np.isfinite(v).all(axis=(-2, -1))
    bad = np.flatnonzero(failed | ~finite.all(axis=-1))
    if bad.size == 0:
        return
    index = int(bad[0])
    reached = np.flatnonzero(~finite[index])
    grid = np.asarray(ts)
    last_good = grid[reached[0] - 1] if reached.size and reached[0] > 0 else grid[0]
    if failed[index]:
        reason = diffrax.RESULTS[jax.tree_util.tree_map(lambda value: value.reshape(-1)[index], result)]
    else:
        reason = "the state became non-finite"
    raise SimulationError(
        f"integration failed for trajectory {index} ({bad.size} of {failed.size} failed) after t = {last_good:.6g} "
        f"of [{grid[0]:g}, {grid[-1]:g}]: {reason}. Raise max_steps (now {max_steps}), loosen rtol/atol, "
        "or check the system and initial state (a singular constraint Jacobian or an exploding force).",
        trajectory=index,
        time=float(last_good),
        reason=reason,
    )


def simulate(
    system: AbstractMechanicalSystem,
    q0: ArrayLike,
    v0: ArrayLike,
    ts: ArrayLike,
    *,
    solver: str | diffrax.AbstractSolver | None = None,
    rtol: float = GROUND_TRUTH_RTOL,
    atol: float = GROUND_TRUTH_ATOL,
    max_steps: int = 200_000,
    dt0: float | None = None,
    kkt: AbstractKKTSolver | str = "auto",
    stabilization: Baumgarte | None = None,
    initial_tolerance: float | None = 1e-8,
    event: Callable[[Array, Array, Array], Array] | None = None,
) -> Solution:
    """Integrate the constrained equations of motion from ``(q0, v0)`` and save on the grid ``ts``.

    Args:
        system: any mechanical system (``MechanicalSystem``, ``mdann.systems.DoublePendulum(...)``, ...).
        q0: initial positions, ``(bodies, dim)`` or a batch ``(B, bodies, dim)``.
        v0: initial velocities, of ``q0``'s shape.
        initial_tolerance: how far ``(q0, v0)`` may be from ``Φ = 0`` and ``Φ̇ = 0`` (mdann refuses
            such a state, it does not project silently: use :func:`mdann.project_to_constraints`);
            ``None`` skips the check (to continue from the end of an earlier solve, which has drifted
            at solver tolerance).
        ts: strictly increasing output times; integration runs from ``ts[0]`` to ``ts[-1]``.
        solver: a Diffrax solver or a name from :data:`SOLVERS`; default 8th-order Dormand–Prince.
        rtol: relative tolerance of the PID step-size controller (ignored by fixed-step solvers,
            which step by ``dt0``); default the ground truth's 1e-10.
        atol: its absolute tolerance; default 1e-12.
        max_steps: the solver's step budget per trajectory.
        dt0: the first (or, for fixed-step solvers, every) step; default chosen by the solver.
        kkt: the KKT solver, or ``"auto"``: Schur complement, or an independent row subset when the
            constraint Jacobian at the first state is rank-deficient (redundant constraints).
        stabilization: optional :class:`~mdann.mechanics.Baumgarte` stabilization.
        event: optional ``(q, v, t) ↦ real`` for one initial state: integration stops where it
            changes sign (the time is located by a root find and stored in ``Solution.event_time``);
            the solution holds the grid samples before the event and then the state at the event.
            Reaching ``ts[-1]`` first is a :class:`SimulationError`.

    Raises:
        ConfigurationError: bad shapes, grid, tolerances or solver name; float64 not enabled.
        ConstraintViolationError: the initial state is off the constraint manifold.
        SimulationError: the solver gave up or the state went non-finite (names trajectory and time).

    Under a JAX transformation (``jax.grad``, ``jax.jit``) the Python-side checks that need values
    are skipped; failures then show as non-finite states and ``Solution.result``.
    """
    require_float64("mdann.simulate")
    grid = validate_time_grid(ts) if is_concrete(ts) else jnp.asarray(ts)
    q0, v0 = jnp.asarray(q0), jnp.asarray(v0)
    _validate_states(system, q0, v0)
    batched = q0.ndim == 3
    q_batch = q0 if batched else q0[None]
    v_batch = v0 if batched else v0[None]
    concrete = is_concrete(system, q_batch, v_batch, grid)
    if concrete and initial_tolerance is not None:
        check_consistent_state(system, q_batch, v_batch, grid[0], tolerance=initial_tolerance)
    if isinstance(kkt, str):
        if kkt != "auto":
            raise ConfigurationError(f"kkt must be 'auto' or a KKT solver object, got {kkt!r}")
        if not concrete:
            raise ConfigurationError("kkt='auto' needs concrete values; pass a KKT solver object under jax transforms")
        kkt = choose_kkt_solver(system, q_batch[0], grid[0])
    if max_steps <= 0:
        raise ConfigurationError(f"max_steps must be positive, got {max_steps}")
    diffrax_solver = make_solver(solver)
    controller = _controller(rtol, atol, diffrax_solver)
    if not isinstance(diffrax_solver, diffrax.AbstractAdaptiveSolver) and dt0 is None:
        raise ConfigurationError("a fixed-step solver needs dt0")
    if event is not None:
        return _simulate_with_event(system, kkt, stabilization, q0, v0, grid, diffrax_solver, controller, max_steps, dt0, event)
    ys, result, num_steps = _simulate_batch(
        system, kkt, stabilization, q_batch, v_batch, grid, diffrax_solver, controller, max_steps, dt0
    )
    if concrete:
        _raise_on_failure(result, ys, grid, max_steps)
    q, v = ys
    if not batched:
        q, v, num_steps, result = jax.tree_util.tree_map(lambda x: x[0], (q, v, num_steps, result))
    return Solution(t=grid, q=q, v=v, num_steps=num_steps, kkt=kkt, result=result)


def _simulate_with_event(system, kkt, stabilization, q0, v0, grid, solver, controller, max_steps, dt0, event) -> Solution:
    if q0.ndim != 2:
        raise ConfigurationError("simulate with an event takes one initial state (bodies, dim), not a batch")
    ys, result, num_steps, saved_times = _simulate_until_event(
        system, kkt, stabilization, q0, v0, grid, solver, controller, max_steps, dt0, event
    )
    if not is_concrete(saved_times):
        raise ConfigurationError("simulate with an event needs concrete values (it cannot run under jax transforms)")
    if bool(result != diffrax.RESULTS.event_occurred):
        if bool(result == diffrax.RESULTS.successful):
            raise SimulationError(
                f"the event did not occur before t = {float(grid[-1]):g}; extend the time grid",
                trajectory=0, time=float(grid[-1]), reason="no event",
            )
        reason = diffrax.RESULTS[result]
        raise SimulationError(
            f"integration failed before the event: {reason}. Raise max_steps (now {max_steps}) or loosen rtol/atol.",
            trajectory=0, time=float("nan"), reason=str(reason),
        )
    t, q, v = _truncate_at_event(saved_times, ys)
    return Solution(t=t, q=q, v=v, num_steps=num_steps, kkt=kkt, result=result, event_time=float(t[-1]))


@eqx.filter_jit
def _integrate(field, args, y0, ts, solver, controller, max_steps, dt0):
    return solve_on_grid(field, args, y0, ts, solver, controller, max_steps, dt0)


def integrate(
    vector_field: Callable[[Array, Any, Any], Any],
    y0: Any,
    ts: ArrayLike,
    *,
    args: Any = None,
    solver: str | diffrax.AbstractSolver | None = None,
    rtol: float = GROUND_TRUTH_RTOL,
    atol: float = GROUND_TRUTH_ATOL,
    max_steps: int = 200_000,
    dt0: float | None = None,
    throw: bool = True,
):
    """Integrate ``dy/dt = vector_field(t, y, args)`` for one PyTree state ``y0``; states on ``ts``.

    Returns ``(ys, result)`` where ``ys`` stacks the states along a leading time axis. With
    ``throw=True`` a failed solve raises :class:`SimulationError`; otherwise check ``result``.
    """
    grid = validate_time_grid(ts) if is_concrete(ts) else jnp.asarray(ts)
    diffrax_solver = make_solver(solver)
    controller = _controller(rtol, atol, diffrax_solver)
    ys, result, _ = _integrate(vector_field, args, y0, grid, diffrax_solver, controller, max_steps, dt0)
    if throw and is_concrete(ys) and bool(result != diffrax.RESULTS.successful):
        raise SimulationError(
            f"integration failed on [{float(grid[0]):g}, {float(grid[-1]):g}]: {diffrax.RESULTS[result]}"
        )
    return ys, result
