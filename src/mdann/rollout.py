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

METHODS = ("rk4", "dopri5")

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
    steps land exactly on the grid), or adaptive ``dopri5`` at ``rtol``/``atol``.

    ``groups`` applies to a batch integrated with shared steps (:func:`rollout_batch`): adaptive
    dopri5 then solves the batch as that many consecutive groups, each with its own step sequence, so
    that the caller, by ordering the batch from easy to hard, keeps a few hard members from setting
    the step size of all the others."""

    method: str = "rk4"
    substeps: int = 1
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 16_384
    groups: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigurationError(f"unknown integrator {self.method!r}; choose one of {', '.join(METHODS)}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigurationError(f"substeps must be a positive integer, got {self.substeps!r}")
        if self.rtol <= 0 or self.atol <= 0 or self.max_steps <= 0:
            raise ConfigurationError("integrator tolerances and max_steps must be positive")
        if isinstance(self.groups, bool) or not isinstance(self.groups, int) or self.groups < 1:
            raise ConfigurationError(f"groups must be a positive integer, got {self.groups!r}")

    def describe(self) -> str:
        if self.method == "rk4":
            return f"rk4 ×{self.substeps} substeps"
        grouping = f", batch in {self.groups} groups by difficulty" if self.groups > 1 else ""
        return f"dopri5 rtol {self.rtol:g} atol {self.atol:g}{grouping}"

    def group_count(self, batch: int) -> int:
        """Groups a shared-step batch of ``batch`` members is solved in: the largest divisor of
        ``batch`` up to ``groups`` (equal groups share one compiled solve); 1 for fixed steps."""
        if self.method == "rk4":
            return 1
        return max(g for g in range(1, min(self.groups, batch) + 1) if batch % g == 0)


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


def _solve(model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, norm: Any):
    """:func:`rollout`, also returning the number of solver steps."""
    z0 = model.encode(q0, v0)
    if integrator.method == "rk4":
        fine = jnp.linspace(ts[0], ts[-1], (ts.shape[0] - 1) * integrator.substeps + 1)
        solver: diffrax.AbstractSolver = ClassicalRK4()
        controller: diffrax.AbstractStepSizeController = diffrax.StepTo(ts=fine)
        dt0, max_steps = None, fine.shape[0] - 1
        adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps)  # every step kept: 6-7 % faster training steps
    else:
        solver = diffrax.Dopri5()
        extra = {} if norm is None else {"norm": norm}
        controller = diffrax.PIDController(rtol=integrator.rtol, atol=integrator.atol, **extra)
        dt0, max_steps = None, integrator.max_steps
        adjoint = None
    ys, result, num_steps = solve_on_grid(model, None, z0, ts, solver, controller, max_steps, dt0, adjoint=adjoint)
    q, v = jax.vmap(lambda *z: model.decode(z))(*ys)
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(v))
    return q, v, (result == diffrax.RESULTS.successful) & finite, num_steps


def rollout_batch(
    model: Any, q0: Array, v0: Array, ts: Array, integrator: Integrator, *, shared_steps: bool = True
) -> tuple[Array, Array, Array]:
    """:func:`rollout` for a batch of initial states ``(B, bodies, dim)``; returns ``(B, T, ...)``.

    With ``shared_steps`` the batch is integrated as one ODE over the stacked state: fixed-step RK4
    does exactly the arithmetic of separate solves, and adaptive dopri5 takes one step sequence
    controlled by the worst member (max-norm), so each member meets the tolerance or better. For
    short training windows this is 2–4× faster than separate solves (one solver loop instead of ``B``
    masked ones; benchmarks/RESULTS.md). With ``integrator.groups > 1`` dopri5 takes one such step
    sequence per group of consecutive members (:meth:`Integrator.group_count` equal groups, solved
    one after another by ``lax.map``): order the batch by difficulty to benefit. Long rollouts,
    where members' hard stretches do not line up, should use ``shared_steps=False``: one step-size
    controller per member (``vmap``).
    """
    if not shared_steps:
        return jax.vmap(lambda a, b: rollout(model, a, b, ts, integrator))(q0, v0)
    batch = q0.shape[0]
    groups = integrator.group_count(batch)

    def solve(states):
        q, v, ok = rollout(_BatchedModel(model), states[0], states[1], ts, integrator, norm=_max_norm)
        return jnp.swapaxes(q, 0, 1), jnp.swapaxes(v, 0, 1), jnp.broadcast_to(ok, states[0].shape[:1])

    if groups == 1:
        return solve((q0, v0))
    split = lambda x: x.reshape((groups, batch // groups) + x.shape[1:])  # noqa: E731
    q, v, ok = jax.lax.map(solve, (split(q0), split(v0)))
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
