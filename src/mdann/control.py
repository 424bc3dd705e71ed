"""Control of the scissor mast's deployment (paper §4.3, MAST.md §5–8).

:func:`exact_inverse_dynamics` prescribes the top level's ascent as a time-dependent *driving
constraint*, integrates the now fully determined DAE on the shared dynamics core until the scissor
rods reach 90° (an event), and recovers the pull ``u(t)`` from the driving constraint's Lagrange
multiplier: the driving force ``−e_z λ_d`` and the actuators' ``B u`` must do the same work along the
mechanism's one free direction ``q̇``, so ``u = −λ_d (e_z·q̇) / (B·q̇)``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mdann.errors import ConfigurationError
from mdann.mechanics import (
    AbstractKKTSolver,
    Baumgarte,
    accelerations_and_multipliers,
    constraint_curvature,
    constraint_jacobian,
)
from mdann.simulate import require_float64, simulate
from mdann.systems.mast import ScissorMast



@dataclasses.dataclass
class Deployment:
    """A deployment of the mast, sampled on ``t`` (the grid up to the event, then the event time).

    ``u``: pull on each base corner (N); ``q``, ``v``: node states; ``levels_height`` and
    ``levels_speed``: ``z`` and ``ż`` of corner 1 of every level ``(T, n + 1)``; the three violations
    are max-abs over all 19n + 10 mechanism rows at each sample (the acceleration one is the true
    ``Φ_q q̈ + γ``, not the stabilized equation).
    """

    mast: ScissorMast
    control: str
    t: np.ndarray
    u: np.ndarray
    q: np.ndarray
    v: np.ndarray
    position_violation: np.ndarray
    velocity_violation: np.ndarray
    acceleration_violation: np.ndarray
    deployment_time: float
    wall_seconds: float
    details: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def levels_height(self) -> np.ndarray:
        return self.q[:, 0::4, 2]

    @property
    def levels_speed(self) -> np.ndarray:
        return self.v[:, 0::4, 2]

    @property
    def speed_error(self) -> np.ndarray:
        """``max |ż − speed|`` over the four top corners, per sample."""
        top = self.v[:, 4 * self.mast.units :, 2]
        return np.abs(top - float(self.mast.speed)).max(axis=1)

    def summary(self) -> dict[str, Any]:
        """The JSON summary of ``mdann mast --json``."""
        return {
            "units": self.mast.units,
            "control": self.control,
            "mass_model": "consistent" if self.mast.consistent_mass else "lumped",
            "constraint_rows": self.mast.constraint_count,
            "coordinates": 3 * self.mast.nodes,
            "max_height": float(self.q[:, 4 * self.mast.units :, 2].max()),
            "extended_height_analytic": self.mast.extended_height,
            "deployment_time": self.deployment_time,
            "deployment_time_analytic": self.mast.deployment_time,
            "max_speed_error": float(self.speed_error.max()),
            "max_constraint_error": float(self.position_violation.max()),
            "max_velocity_constraint_error": float(self.velocity_violation.max()),
            "max_acceleration_constraint_error": float(self.acceleration_violation.max()),
            "wall_seconds": self.wall_seconds,
            **self.details,
            "t": self.t.tolist(),
            "u": self.u.tolist(),
        }


def _mechanism(mast: ScissorMast) -> ScissorMast:
    """The same mast without driving constraint and without control: the mechanism's rows only."""
    return ScissorMast(**mast.parameters())


def _driven(mast: ScissorMast) -> ScissorMast:
    """The same mast with the driving constraint and without control (inverse dynamics)."""
    return ScissorMast(**mast.parameters(), driven=True)


@eqx.filter_jit
def _sample_quantities(driven: ScissorMast, mechanism: ScissorMast, kkt: AbstractKKTSolver, stabilization, t, q, v):
    """Per sample: the pull from the driving multiplier, the same pull by power balance, and the
    mechanism's violations at position, velocity and acceleration level."""
    directions = driven.base_force_directions(q.dtype)
    load = driven.load_force(q.dtype)

    def one(t_, q_, v_):
        a, multipliers = accelerations_and_multipliers(driven, q_, v_, t_, kkt=kkt, stabilization=stabilization)
        flat_v = v_.reshape(-1)
        pull_work = directions.reshape(-1) @ flat_v
        u = -multipliers[-1] * v_[4 * driven.units, 2] / pull_work
        mass_times_a = (driven.mass[:, None] * a).reshape(-1) if driven.mass.ndim == 1 else driven.mass @ a.reshape(-1)
        u_power = (flat_v @ mass_times_a - load.reshape(-1) @ flat_v) / pull_work
        jacobian = constraint_jacobian(mechanism, q_, t_)
        phi = mechanism.constraints(q_, t_)
        phi_dot = jacobian @ flat_v
        phi_ddot = jacobian @ a.reshape(-1) + constraint_curvature(mechanism, q_, v_, t_)
        return u, u_power, jnp.max(jnp.abs(phi)), jnp.max(jnp.abs(phi_dot)), jnp.max(jnp.abs(phi_ddot))

    return jax.lax.map(lambda sample: one(*sample), (t, q, v), batch_size=64)  # bounded memory: C × N Jacobians


def exact_inverse_dynamics(
    mast: ScissorMast,
    *,
    dt: float = 0.1,
    solver: str = "dopri8",
    rtol: float = 1e-12,
    atol: float = 1e-14,
    stabilization: Baumgarte | None = None,
) -> Deployment:
    """The pull ``u(t)`` that makes the top level rise at ``mast.speed`` from the folded state to
    full extension, by inverse dynamics through the KKT system (see the module docstring).

    ``dt`` is the output spacing (0.1 s, as in MAST.md §7); the deployment ends at the event, located
    to solver tolerance, whose state is the last sample.
    Default: Dopri8 at rtol 1e-12 / atol 1e-14 without stabilization. With the driving constraint the
    motion is smooth and fully determined, the solver takes a few dozen steps, and the drift stays
    below 1e-10 on every row; Baumgarte stabilization (``stabilization=Baumgarte(5, 5)``, MAST.md's
    choice) makes the equations stiffer and needs ten times the steps for the same accuracy.
    """
    require_float64("mast inverse dynamics")
    if not (dt > 0 and np.isfinite(dt)):
        raise ConfigurationError(f"dt must be positive and finite, got {dt!r}")
    driven = _driven(mast)
    q0, v0 = mast.initial_state()
    horizon = 1.5 * mast.deployment_time + 1.0  # the event ends the solve well before
    ts = jnp.arange(0.0, horizon + dt / 2, dt)
    started = time.perf_counter()
    solution = simulate(
        driven, q0, v0, ts, solver=solver, rtol=rtol, atol=atol, stabilization=stabilization,
        event=mast.deployment_event,
    )
    u, u_power, phi, phi_dot, phi_ddot = _sample_quantities(driven, _mechanism(mast), solution.kkt, stabilization, solution.t, solution.q, solution.v)
    u = np.asarray(u)
    wall = time.perf_counter() - started
    closed_form = np.asarray(jax.vmap(mast.closed_form_control)(solution.t)) if not mast.consistent_mass else None
    details = {
        "solver": f"{solver} rtol {rtol:g} atol {atol:g}",
        "stabilization": None if stabilization is None else {"alpha": stabilization.alpha, "beta": stabilization.beta},
        "kkt": type(solution.kkt).__name__,
        "independent_rows": len(getattr(solution.kkt, "rows", ())) or None,
        "solver_steps": int(solution.num_steps),
        "max_abs_u_power_balance_difference": float(np.abs(np.asarray(u_power) - u).max()),
    }
    if closed_form is not None:
        details["max_abs_u_error_closed_form"] = float(np.abs(u - closed_form).max())
    return Deployment(
        mast=mast,
        control="exact",
        t=np.asarray(solution.t),
        u=u,
        q=np.asarray(solution.q),
        v=np.asarray(solution.v),
        position_violation=np.asarray(phi),
        velocity_violation=np.asarray(phi_dot),
        acceleration_violation=np.asarray(phi_ddot),
        deployment_time=float(solution.event_time),
        wall_seconds=wall,
        details=details,
    )


__all__ = ["Deployment", "exact_inverse_dynamics"]

