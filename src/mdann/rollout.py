"""Roll a learned model (or the true dynamics) out from Cartesian initial states on a time grid.

Shared by training (short windows, fixed-step RK4 or dopri5, differentiable) and evaluation (long
rollouts, dopri5 in float64 with an RK4 fallback).
"""

from __future__ import annotations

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

ADAPTIVE_SOLVERS: dict[str, Callable[[], diffrax.AbstractAdaptiveSolver]] = {
    "dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5, "bosh3": diffrax.Bosh3, "dopri8": diffrax.Dopri8,
}
METHODS = ("rk4", *ADAPTIVE_SOLVERS)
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
class Integrator:
    """How a model is integrated: fixed-step ``rk4`` with ``substeps`` steps per grid interval (the
    steps land exactly on the grid), or adaptive ``dopri5`` at ``rtol``/``atol`` (or another adaptive
    explicit tableau of :data:`ADAPTIVE_SOLVERS`: ``tsit5``, ``bosh3``, ``dopri8``).

    ``groups`` applies to a batch integrated with shared steps (:func:`rollout_batch`): the batch is
    solved as that many consecutive groups, so that the caller, by ordering the batch from easy to
    hard, keeps a few hard members from setting the step size of all the others. Adaptive dopri5
    gives each group its own step sequence.

    ``window_tolerance`` (RK4 only) makes the substeps a per-window schedule: each training window
    gets the fewest substeps among ``1, 2, 4, …, substeps`` for which the *true* dynamics reach a
    window loss of at most ``window_tolerance`` (computed once per dataset), and each group of a
    sorted batch takes the count of its hardest window (:func:`substep_levels`). Training is then a
    scan of fixed steps: no rejected steps, no recomputation in the backward pass, and a cost that
    does not grow as the model learns a stiff system."""

    method: str = "rk4"
    substeps: int = 1
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 16_384
    groups: int = 1
    window_tolerance: float | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigurationError(f"unknown integrator {self.method!r}; choose one of {', '.join(METHODS)}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigurationError(f"substeps must be a positive integer, got {self.substeps!r}")
        if self.rtol <= 0 or self.atol <= 0 or self.max_steps <= 0:
            raise ConfigurationError("integrator tolerances and max_steps must be positive")
        if isinstance(self.groups, bool) or not isinstance(self.groups, int) or self.groups < 1:
            raise ConfigurationError(f"groups must be a positive integer, got {self.groups!r}")
        if self.window_tolerance is not None:
            if self.method != "rk4":
                raise ConfigurationError("a per-window substep schedule (window_tolerance) needs method 'rk4'")
            if not (self.window_tolerance > 0 and np.isfinite(self.window_tolerance)):
                raise ConfigurationError(f"window_tolerance must be positive and finite, got {self.window_tolerance!r}")
            if self.substeps & (self.substeps - 1):
                raise ConfigurationError(f"a per-window schedule needs a power of two as its largest substep count, got {self.substeps}")

    @property
    def adaptive(self) -> bool:
        """Whether the steps are chosen by error control (every method but ``rk4``)."""
        return self.method != "rk4"

    @property
    def per_window(self) -> bool:
        """Whether the substeps are chosen per window (see the class docstring)."""
        return self.window_tolerance is not None

    @property
    def substep_choices(self) -> tuple[int, ...]:
        """The substep counts a per-window schedule chooses from: ``1, 2, 4, …, substeps``."""
        return tuple(2**k for k in range(self.substeps.bit_length())) if self.per_window else (self.substeps,)

    def with_substeps(self, substeps: int) -> Integrator:
        """Plain fixed-step RK4 with ``substeps`` substeps (one level of a per-window schedule)."""
        return Integrator("rk4", substeps, max_steps=self.max_steps)

    def describe(self) -> str:
        if self.per_window:
            return (f"rk4 with 1-{self.substeps} substeps per window (true-dynamics window loss <= {self.window_tolerance:g}), "
                    f"batch in {self.groups} groups by difficulty")
        if self.method == "rk4":
            return f"rk4 ×{self.substeps} substeps"
        grouping = f", batch in {self.groups} groups by difficulty" if self.groups > 1 else ""
        return f"{self.method} rtol {self.rtol:g} atol {self.atol:g}{grouping}"

    def group_count(self, batch: int) -> int:
        """Groups a shared-step batch of ``batch`` members is solved in: the largest divisor of
        ``batch`` up to ``groups`` (equal groups share one compiled solve); 1 for uniform fixed steps."""
        if self.method == "rk4" and not self.per_window:
            return 1
        return max(g for g in range(1, min(self.groups, batch) + 1) if batch % g == 0)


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
    z0 = model.encode(q0, v0)
    if integrator.per_window:
        raise ConfigurationError("a per-window substep schedule integrates a sorted batch: use rollout_batch with levels")
    if integrator.method == "rk4" and integrator.substeps * (ts.shape[0] - 1) <= SCAN_LIMIT:
        ys = _fixed_step_solve(model, z0, ts, integrator.substeps)
        q, v = jax.vmap(lambda *z: model.decode(z))(*ys)
        finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(v))
        return q, v, finite, jnp.asarray(integrator.substeps * (ts.shape[0] - 1))
    if integrator.method == "rk4":
        fine = jnp.linspace(ts[0], ts[-1], (ts.shape[0] - 1) * integrator.substeps + 1)
        solver: diffrax.AbstractSolver = ClassicalRK4()
        controller: diffrax.AbstractStepSizeController = diffrax.StepTo(ts=fine)
        dt0, max_steps = None, fine.shape[0] - 1
        adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps)  # every step kept: 6-7 % faster training steps
    else:
        solver = ADAPTIVE_SOLVERS[integrator.method]()
        extra = {} if norm is None else {"norm": norm}
        controller = diffrax.PIDController(rtol=integrator.rtol, atol=integrator.atol, **extra)
        dt0, max_steps = None, integrator.max_steps
        adjoint = None
    ys, result, num_steps = solve_on_grid(model, None, z0, ts, solver, controller, max_steps, dt0, adjoint=adjoint)
    q, v = jax.vmap(lambda *z: model.decode(z))(*ys)
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(v))
    return q, v, (result == diffrax.RESULTS.successful) & finite, num_steps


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
