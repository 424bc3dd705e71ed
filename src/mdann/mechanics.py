"""The dynamics core: accelerations and Lagrange multipliers from the index-1 KKT system.

A mechanical system in Cartesian coordinates is four things: a constant mass matrix ``M``, a potential
``V(q)``, holonomic constraints ``Φ(q, t) = 0`` and an external generalized force ``F(q, v, t)``.
Differentiating the constraints twice in time (seed paper Eq. 6–7) gives the index-1 system (Eq. 8)::

    [ M    Φ_qᵀ ] [ q̈ ]   [ F − ∇V ]
    [ Φ_q  0    ] [ λ  ] = [ −γ     ],     γ = (Φ_q q̇)_q q̇ + 2 Φ_qt q̇ + Φ_tt,

so that ``Φ̈ = Φ_q q̈ + γ = 0``. The time-derivative terms come from nested forward-mode
differentiation of ``Φ`` along ``(q̇, 1)``; nothing is written by hand per system.

Ground truth, every constrained learned model and the control optimizer call the functions of this
module. It imports nothing else of mdann but its error types.

Shapes: positions and velocities of one state are ``(bodies, dim)``; the flat coordinate vector has
``N = bodies * dim`` entries, body-major (``x1, y1, z1, x2, ...``), which is also the ordering of a
full mass matrix.

Redundant constraints (``Φ_q`` rank-deficient, as in the scissor mast) make the KKT matrix singular.
Two solvers handle them: :class:`IndependentRows` solves with an independent subset of the rows
(chosen by a column-pivoted QR of ``Φ_qᵀ``, see :func:`select_independent_rows`), which is fast and
differentiable, and :class:`PseudoInverse` solves the Schur complement in the least-squares
(minimum-norm) sense. Both give the same accelerations; only the split of the multipliers among the
redundant rows differs. :func:`choose_kkt_solver` picks the independent-subset route automatically.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from mdann.errors import ConfigurationError, ConstraintViolationError

Positions = Float[Array, "bodies dim"]
Velocities = Float[Array, "bodies dim"]
Scalar = Float[Array, ""]


def is_concrete(*trees: Any) -> bool:
    """True when no array leaf in ``trees`` is a JAX tracer, so values can be inspected in Python."""
    leaves = jax.tree_util.tree_leaves(trees)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


# --------------------------------------------------------------------------------------------------
# Mass matrix


def validate_mass(mass: ArrayLike) -> None:
    """Raise :class:`ConfigurationError` unless ``mass`` is positive per-body masses or an SPD matrix."""
    m = np.asarray(mass, dtype=np.float64)
    if m.ndim == 1:
        if m.size == 0:
            raise ConfigurationError("mass must hold at least one body, got an empty array")
        if not np.all(np.isfinite(m)) or np.any(m <= 0):
            raise ConfigurationError(f"masses must be positive and finite, got {m.tolist()}")
    elif m.ndim == 2:
        if m.shape[0] != m.shape[1]:
            raise ConfigurationError(f"a full mass matrix must be square, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise ConfigurationError("the mass matrix has non-finite entries")
        if not np.allclose(m, m.T, rtol=1e-12, atol=1e-12 * np.abs(m).max()):
            raise ConfigurationError("the mass matrix must be symmetric")
        smallest = np.linalg.eigvalsh(m).min()
        if smallest <= 0:
            raise ConfigurationError(
                f"the mass matrix must be positive definite; its smallest eigenvalue is {smallest:.3g}"
            )
    else:
        raise ConfigurationError(
            f"mass must be per-body masses (bodies,) or a full (N, N) matrix, got shape {m.shape}"
        )


def body_count(mass: ArrayLike, dim: int) -> int:
    """How many bodies per-body masses ``(bodies,)`` or a full ``(bodies·dim, bodies·dim)`` mass matrix describe."""
    shape = np.shape(mass)
    return int(shape[0]) if len(shape) == 1 else int(shape[0]) // dim


def mass_matrix(mass: Array, dim: int) -> Float[Array, "N N"]:
    """The dense ``N × N`` mass matrix, from per-body masses (repeated over ``dim`` axes) or as given."""
    if mass.ndim == 1:
        return jnp.diag(jnp.repeat(mass, dim))
    return mass


def apply_inverse_mass(mass: Array, rhs: Float[Array, "N ..."], dim: int) -> Float[Array, "N ..."]:
    """``M⁻¹ rhs`` for per-body masses (a division) or a full SPD matrix (a Cholesky solve)."""
    if mass.ndim == 1:
        per_coordinate = jnp.repeat(mass, dim)
        return rhs / per_coordinate.reshape((-1,) + (1,) * (rhs.ndim - 1))
    return jsl.cho_solve(jsl.cho_factor(mass), rhs)


def kinetic_energy(mass: Array, v: Velocities) -> Scalar:
    """``½ vᵀ M v`` of one state."""
    if mass.ndim == 1:
        return 0.5 * jnp.sum(mass[:, None] * v**2)
    flat = v.reshape(-1)
    return 0.5 * flat @ mass @ flat


# --------------------------------------------------------------------------------------------------
# Systems


class AbstractMechanicalSystem(eqx.Module):
    """A constrained mechanical system in Cartesian coordinates.

    Subclasses provide ``mass`` (per-body masses ``(bodies,)`` or a full SPD ``(N, N)`` matrix) and
    :meth:`potential`; they override :meth:`constraints` and :meth:`force` where they have any.
    """

    mass: eqx.AbstractVar[Array]

    @abc.abstractmethod
    def potential(self, q: Positions) -> Scalar:
        """Potential energy ``V(q)`` of one configuration."""

    def constraints(self, q: Positions, t: Scalar) -> Float[Array, " constraints"]:
        """Holonomic constraints ``Φ(q, t)``; zero on the admissible set. None by default."""
        del t
        return jnp.zeros((0,), dtype=q.dtype)

    def force(self, q: Positions, v: Velocities, t: Scalar) -> Float[Array, "bodies dim"] | None:
        """External (non-potential) generalized force ``F(q, v, t)``; ``None`` when there is none."""
        del q, v, t
        return None

    def energy(self, q: Float[Array, "*batch bodies dim"], v: Float[Array, "*batch bodies dim"]):
        """Total energy ``T + V`` of one state or of any batch of states (a trajectory, a dataset)."""
        return total_energy(self, q, v)


class MechanicalSystem(AbstractMechanicalSystem):
    """A system given by its parts, for users' own models.

    Example::

        system = mdann.MechanicalSystem(
            mass=jnp.array([1.0, 100.0]),
            potential=lambda q: 9.81 * (q[0, 1] + 100.0 * q[1, 1]),
            constraints=lambda q, t: jnp.array([q[0] @ q[0] - 1.0, (q[1] - q[0]) @ (q[1] - q[0]) - 1.0]),
        )
    """

    mass: Array
    potential_fn: Callable[[Array], Array]
    constraints_fn: Callable[[Array, Array], Array] | None
    force_fn: Callable[[Array, Array, Array], Array] | None

    def __init__(
        self,
        mass: ArrayLike,
        potential: Callable[[Array], Array],
        constraints: Callable[[Array, Array], Array] | None = None,
        force: Callable[[Array, Array, Array], Array] | None = None,
    ):
        if is_concrete(mass):
            validate_mass(mass)
            if not isinstance(mass, jax.Array):
                mass = np.asarray(mass, dtype=np.float64)  # exact whatever JAX's precision mode is now
        if not callable(potential):
            raise ConfigurationError("potential must be a callable q -> scalar")
        for name, fn in (("constraints", constraints), ("force", force)):
            if fn is not None and not callable(fn):
                raise ConfigurationError(f"{name} must be callable or None")
        self.mass = mass if isinstance(mass, np.ndarray) else jnp.asarray(mass)
        self.potential_fn = potential
        self.constraints_fn = constraints
        self.force_fn = force

    # The shapes the user's functions return are checked where they are called; shapes are static,
    # so inside jit this happens once, while tracing, and the error names the function.
    def potential(self, q: Positions) -> Scalar:
        energy = jnp.asarray(self.potential_fn(q))
        if energy.size != 1:
            raise ConfigurationError(f"potential returned shape {energy.shape} for positions of shape {q.shape}; it must return a scalar")
        return energy.reshape(())

    def constraints(self, q: Positions, t: Scalar) -> Float[Array, " constraints"]:
        if self.constraints_fn is None:
            return jnp.zeros((0,), dtype=q.dtype)
        phi = jnp.atleast_1d(jnp.asarray(self.constraints_fn(q, t)))
        if phi.ndim != 1:
            raise ConfigurationError(
                f"constraints returned shape {phi.shape} for positions of shape {q.shape}; it must return a vector (C,) of residuals"
            )
        return phi

    def force(self, q: Positions, v: Velocities, t: Scalar) -> Float[Array, "bodies dim"] | None:
        force = None if self.force_fn is None else self.force_fn(q, v, t)
        if force is None:
            return None
        force = jnp.asarray(force)
        if force.shape != q.shape:
            raise ConfigurationError(f"force returned shape {force.shape}; it must return one force per body, shape {q.shape} like the positions")
        return force


def total_energy(system: AbstractMechanicalSystem, q: Array, v: Array) -> Array:
    """``T + V`` for states of shape ``(*batch, bodies, dim)``; returns shape ``batch``."""
    single = lambda q_, v_: kinetic_energy(system.mass, v_) + system.potential(q_)  # noqa: E731
    batch_shape = q.shape[:-2]
    flat_q = q.reshape((-1,) + q.shape[-2:])
    flat_v = v.reshape((-1,) + v.shape[-2:])
    return jax.vmap(single)(flat_q, flat_v).reshape(batch_shape)


# --------------------------------------------------------------------------------------------------
# Constraint kinematics (Eq. 6–7), all by automatic differentiation


def _time(t: ArrayLike, like: Array) -> Scalar:
    return jnp.asarray(t, dtype=like.dtype)


def constraint_jacobian(system: AbstractMechanicalSystem, q: Positions, t: ArrayLike) -> Float[Array, "C N"]:
    """``Φ_q``: the constraint Jacobian with respect to the flat coordinates."""
    t = _time(t, q)
    return jax.jacfwd(lambda flat: system.constraints(flat.reshape(q.shape), t))(q.reshape(-1))


def velocity_constraint(
    system: AbstractMechanicalSystem, q: Positions, v: Velocities, t: ArrayLike
) -> Float[Array, " C"]:
    """``Φ̇ = Φ_q q̇ + Φ_t`` (Eq. 6), a directional derivative of ``Φ`` along ``(q̇, 1)``."""
    t = _time(t, q)
    _, phi_dot = jax.jvp(system.constraints, (q, t), (v, jnp.ones_like(t)))
    return phi_dot


def constraint_curvature(
    system: AbstractMechanicalSystem, q: Positions, v: Velocities, t: ArrayLike
) -> Float[Array, " C"]:
    """``γ = (Φ_q q̇)_q q̇ + 2 Φ_qt q̇ + Φ_tt``: the part of ``Φ̈`` (Eq. 7) that does not involve ``q̈``.

    It is the derivative of ``Φ̇(q, q̇, t)`` along ``(q̇, 1)`` with ``q̇`` held fixed.
    """
    t = _time(t, q)
    _, gamma = jax.jvp(
        lambda q_, t_: velocity_constraint(system, q_, v, t_), (q, t), (v, jnp.ones_like(t))
    )
    return gamma


def generalized_force(
    system: AbstractMechanicalSystem, q: Positions, v: Velocities, t: ArrayLike
) -> Float[Array, "bodies dim"]:
    """``F − ∇V``: external force plus the conservative force of the potential."""
    conservative = -jax.grad(system.potential)(q)
    external = system.force(q, v, _time(t, q))
    return conservative if external is None else conservative + external


# --------------------------------------------------------------------------------------------------
# KKT solvers


class AbstractKKTSolver(eqx.Module):
    """Solves ``[[M, Jᵀ], [J, 0]] [a; λ] = [f; −γ]`` for the flat acceleration ``a`` and multipliers ``λ``."""

    @abc.abstractmethod
    def solve(
        self, mass: Array, jacobian: Float[Array, "C N"], force: Float[Array, " N"], curvature: Float[Array, " C"]
    ) -> tuple[Float[Array, " N"], Float[Array, " C"]]:
        """Return ``(a, λ)``."""


def _schur_parts(mass: Array, jacobian: Array, force: Array, curvature: Array):
    """``M⁻¹f``, ``M⁻¹Jᵀ`` and the Schur complement system ``(J M⁻¹ Jᵀ) λ = J M⁻¹ f + γ``."""
    dim = force.shape[0] // mass.shape[0]  # used for per-body masses only
    inv_mass_force = apply_inverse_mass(mass, force, dim)
    inv_mass_jac_t = apply_inverse_mass(mass, jacobian.T, dim)
    schur = jacobian @ inv_mass_jac_t
    rhs = jacobian @ inv_mass_force + curvature
    return inv_mass_force, inv_mass_jac_t, schur, rhs


def unrolled_cholesky_solve(matrix: Float[Array, "C C"], rhs: Float[Array, " C"]) -> Float[Array, " C"]:
    """Solve an SPD system by a Cholesky factorization written out entry by entry.

    For the few constraints of a pendulum this is plain elementwise arithmetic, which XLA fuses and
    vectorizes across a batch; LAPACK's factorization is a separate call per tiny matrix and made a
    whole batched ground-truth solve 1.9× slower (benchmarks/RESULTS.md). Cost grows as ``C³``, so it
    is used only up to :attr:`SchurComplement.unroll_limit` rows.
    """
    size = matrix.shape[0]
    factor: list[list[Array]] = [[None] * size for _ in range(size)]  # type: ignore[list-item]
    for j in range(size):
        factor[j][j] = jnp.sqrt(matrix[j, j] - sum((factor[j][k] ** 2 for k in range(j)), jnp.zeros((), matrix.dtype)))
        for i in range(j + 1, size):
            partial = sum((factor[i][k] * factor[j][k] for k in range(j)), jnp.zeros((), matrix.dtype))
            factor[i][j] = (matrix[i, j] - partial) / factor[j][j]
    forward: list[Array] = []
    for i in range(size):
        forward.append((rhs[i] - sum((factor[i][k] * forward[k] for k in range(i)), jnp.zeros((), rhs.dtype))) / factor[i][i])
    solution: list[Array] = [None] * size  # type: ignore[list-item]
    for i in reversed(range(size)):
        partial = sum((factor[k][i] * solution[k] for k in range(i + 1, size)), jnp.zeros((), rhs.dtype))
        solution[i] = (forward[i] - partial) / factor[i][i]
    return jnp.stack(solution)


class SchurComplement(AbstractKKTSolver):
    """Cholesky solve of the Schur complement ``J M⁻¹ Jᵀ`` (Eq. 9 without forming the inverse).

    Needs independent constraint rows. Cost ``O(N C² + C³)``, and ``O(N C)`` for diagonal ``M``.
    Up to ``unroll_limit`` constraints the factorization is unrolled (see
    :func:`unrolled_cholesky_solve`); above it, LAPACK's.
    """

    unroll_limit: int = eqx.field(static=True, default=8)

    def solve(self, mass, jacobian, force, curvature):
        inv_mass_force, inv_mass_jac_t, schur, rhs = _schur_parts(mass, jacobian, force, curvature)
        if schur.shape[0] <= self.unroll_limit:
            multipliers = unrolled_cholesky_solve(schur, rhs)
        else:
            multipliers = jsl.cho_solve(jsl.cho_factor(schur), rhs)
        return inv_mass_force - inv_mass_jac_t @ multipliers, multipliers


class DenseKKT(AbstractKKTSolver):
    """LU solve of the full ``(N + C)²`` KKT matrix of Eq. 8, the literal reading of Eq. 9.

    Needs independent constraint rows. Slower than :class:`SchurComplement`; kept as a second
    formulation to check it against and for mass matrices one does not want to factor separately.
    """

    def solve(self, mass, jacobian, force, curvature):
        n, c = jacobian.shape[1], jacobian.shape[0]
        kkt = jnp.block([[mass_matrix(mass, n // mass.shape[0]), jacobian.T], [jacobian, jnp.zeros((c, c), jacobian.dtype)]])
        solution = jnp.linalg.solve(kkt, jnp.concatenate([force, -curvature]))
        return solution[:n], solution[n:]


class PseudoInverse(AbstractKKTSolver):
    """Least-squares solve for redundant constraints: the minimum-norm multipliers.

    The Schur complement ``J M⁻¹ Jᵀ`` is symmetric positive semi-definite; its eigenvalues below
    ``rcond`` times the largest are treated as zero. The accelerations are unique even though the
    multipliers are not. Meant for forward simulation: derivatives through an eigendecomposition
    with repeated (zero) eigenvalues are not reliable, so use :class:`IndependentRows` to differentiate.
    """

    rcond: float = 1e-10

    def solve(self, mass, jacobian, force, curvature):
        inv_mass_force, inv_mass_jac_t, schur, rhs = _schur_parts(mass, jacobian, force, curvature)
        eigenvalues, eigenvectors = jnp.linalg.eigh(schur)
        keep = eigenvalues > self.rcond * jnp.max(eigenvalues)
        inverse = jnp.where(keep, 1.0 / jnp.where(keep, eigenvalues, 1.0), 0.0)
        multipliers = eigenvectors @ (inverse * (eigenvectors.T @ rhs))
        return inv_mass_force - inv_mass_jac_t @ multipliers, multipliers


class SquareJacobian(AbstractKKTSolver):
    """For as many independent constraints as coordinates (a kinematically driven mechanism, zero
    degrees of freedom, as in inverse dynamics): the constraints alone fix the accelerations,
    ``Φ_q q̈ = −γ``, and the multipliers follow from ``Φ_qᵀ λ = F − M q̈``. One LU factorization of
    ``Φ_q`` (``N³/3``) replaces forming and factoring the Schur complement (``N³ + N³/3``)."""

    def solve(self, mass, jacobian, force, curvature):
        factors = jsl.lu_factor(jacobian)
        accelerations = jsl.lu_solve(factors, -curvature)
        dim = force.shape[0] // mass.shape[0]
        mass_times_a = jnp.repeat(mass, dim) * accelerations if mass.ndim == 1 else mass @ accelerations
        return accelerations, jsl.lu_solve(factors, force - mass_times_a, trans=1)


class IndependentRows(AbstractKKTSolver):
    """Solve with an independent subset of the constraint rows; the other rows get zero multipliers.

    The subset must stay independent along the motion (it does for the mast over its deployment;
    :func:`select_independent_rows` picks one at a given state). Residuals are still evaluated on
    every row by :func:`constraint_residuals`.
    """

    rows: tuple[int, ...] = eqx.field(static=True)
    inner: AbstractKKTSolver = SchurComplement()

    def solve(self, mass, jacobian, force, curvature):
        index = jnp.asarray(self.rows, dtype=jnp.int32)
        accelerations, reduced = self.inner.solve(mass, jacobian[index], force, curvature[index])
        multipliers = jnp.zeros(jacobian.shape[0], reduced.dtype).at[index].set(reduced)
        return accelerations, multipliers


def select_independent_rows(jacobian: ArrayLike, rtol: float = 1e-10) -> tuple[int, ...]:
    """Indices of a maximal independent set of rows of ``Φ_q``, by column-pivoted QR of ``Φ_qᵀ``.

    The rank is the number of diagonal entries of ``R`` above ``rtol`` times the largest; the rows
    returned are sorted.
    """
    jac = jnp.asarray(jacobian)
    if jac.shape[0] == 0:
        return ()
    _, r, pivots = jsl.qr(jac.T, mode="economic", pivoting=True)
    diagonal = np.abs(np.asarray(jnp.diag(r)))
    rank = int(np.sum(diagonal > rtol * diagonal.max())) if diagonal.size and diagonal.max() > 0 else 0
    return tuple(sorted(int(i) for i in np.asarray(pivots)[:rank]))


def constraint_rank(jacobian: ArrayLike, rtol: float = 1e-10) -> int:
    """Numerical rank of ``Φ_q`` from its singular values (relative threshold ``rtol``)."""
    jac = np.asarray(jacobian, dtype=np.float64)
    if jac.size == 0:
        return 0
    singular_values = np.linalg.svd(jac, compute_uv=False)
    return int(np.sum(singular_values > rtol * singular_values.max())) if singular_values.max() > 0 else 0


_compiled_jacobian = eqx.filter_jit(constraint_jacobian)


def choose_kkt_solver(system: AbstractMechanicalSystem, q: Positions, t: ArrayLike = 0.0) -> AbstractKKTSolver:
    """The Schur complement for independent constraints; an independent subset when ``Φ_q(q, t)`` is
    rank-deficient; :class:`SquareJacobian` when the independent rows fix every coordinate (zero
    degrees of freedom). Needs concrete (non-traced) values."""
    q = jnp.asarray(q)
    jac = _compiled_jacobian(system, q, _time(t, q))
    rank = constraint_rank(jac) if jac.shape[0] else 0
    inner = SquareJacobian() if rank == jac.shape[1] else SchurComplement()
    if jac.shape[0] == 0 or rank == jac.shape[0]:
        return inner
    return IndependentRows(select_independent_rows(jac), inner=inner)


# --------------------------------------------------------------------------------------------------
# Dynamics


class Baumgarte(eqx.Module):
    """Baumgarte stabilization: replace ``Φ̈ = 0`` by ``Φ̈ + 2α Φ̇ + β² Φ = 0`` (off by default)."""

    alpha: float = 5.0
    beta: float = 5.0


def accelerations_and_multipliers(
    system: AbstractMechanicalSystem,
    q: Positions,
    v: Velocities,
    t: ArrayLike = 0.0,
    *,
    kkt: AbstractKKTSolver = SchurComplement(),
    stabilization: Baumgarte | None = None,
) -> tuple[Float[Array, "bodies dim"], Float[Array, " constraints"]]:
    """Solve the index-1 KKT system (Eq. 8–9) for ``q̈`` and the Lagrange multipliers ``λ``.

    The constraint force on the bodies is ``−Φ_qᵀ λ``.
    """
    accelerations, multipliers, _, _ = kkt_solution(system, q, v, t, kkt=kkt, stabilization=stabilization)
    return accelerations, multipliers


def kkt_solution(
    system: AbstractMechanicalSystem,
    q: Positions,
    v: Velocities,
    t: ArrayLike = 0.0,
    *,
    kkt: AbstractKKTSolver = SchurComplement(),
    stabilization: Baumgarte | None = None,
) -> tuple[Float[Array, "bodies dim"], Float[Array, " constraints"], Float[Array, "constraints N"], Float[Array, " constraints"]]:
    """``(q̈, λ, Φ_q, γ)`` of one state: :func:`accelerations_and_multipliers` with the constraint
    Jacobian and the (unstabilized) curvature ``γ`` it used, for callers that also
    need the constraint residuals (``Φ_q q̇``, ``Φ_q q̈ + γ``) without computing them twice."""
    t = _time(t, q)
    force = generalized_force(system, q, v, t).reshape(-1)
    jacobian = constraint_jacobian(system, q, t)
    if jacobian.shape[0] == 0:
        free = apply_inverse_mass(system.mass, force, q.shape[-1])
        return free.reshape(q.shape), jnp.zeros((0,), q.dtype), jacobian, jnp.zeros((0,), q.dtype)
    curvature = constraint_curvature(system, q, v, t)
    right_hand_side = curvature
    if stabilization is not None:
        right_hand_side = (
            curvature
            + 2.0 * stabilization.alpha * velocity_constraint(system, q, v, t)
            + stabilization.beta**2 * system.constraints(q, t)
        )
    accelerations, multipliers = kkt.solve(system.mass, jacobian, force, right_hand_side)
    return accelerations.reshape(q.shape), multipliers, jacobian, curvature


def accelerations(
    system: AbstractMechanicalSystem,
    q: Positions,
    v: Velocities,
    t: ArrayLike = 0.0,
    *,
    kkt: AbstractKKTSolver = SchurComplement(),
    stabilization: Baumgarte | None = None,
) -> Float[Array, "bodies dim"]:
    """``q̈`` of one state (see :func:`accelerations_and_multipliers`)."""
    return accelerations_and_multipliers(system, q, v, t, kkt=kkt, stabilization=stabilization)[0]


def constraint_residuals(
    system: AbstractMechanicalSystem,
    q: Positions,
    v: Velocities,
    t: ArrayLike = 0.0,
    *,
    kkt: AbstractKKTSolver = SchurComplement(),
    stabilization: Baumgarte | None = None,
) -> dict[str, Float[Array, " constraints"]]:
    """Residuals of every constraint row at position (``Φ``), velocity (``Φ̇``) and acceleration
    (``Φ̈ = Φ_q q̈ + γ``, with ``q̈`` from the KKT solve) level, for one state."""
    a = accelerations(system, q, v, t, kkt=kkt, stabilization=stabilization)
    jacobian = constraint_jacobian(system, q, t)
    return {
        "position": system.constraints(q, _time(t, q)),
        "velocity": velocity_constraint(system, q, v, t),
        "acceleration": jacobian @ a.reshape(-1) + constraint_curvature(system, q, v, t),
    }


# --------------------------------------------------------------------------------------------------
# Consistent initial states


def project_to_constraints(
    system: AbstractMechanicalSystem,
    q: Positions,
    v: Velocities,
    t: ArrayLike = 0.0,
    *,
    tol: float = 1e-12,
    max_iterations: int = 50,
) -> tuple[Positions, Velocities, Array]:
    """Move ``(q, v)`` onto ``Φ = 0`` and ``Φ̇ = 0`` by minimum-norm corrections.

    Positions: Gauss–Newton iterations ``q ← q − Φ_q⁺ Φ`` until ``max|Φ| ≤ tol``; velocities: one
    exact linear projection ``v ← v − Φ_q⁺ Φ̇``. Least-squares steps make redundant sets work too.
    Returns ``(q, v, converged)``; jit- and vmap-compatible. Concrete non-finite inputs are refused
    (a traced NaN comes back with ``converged`` false).
    """
    for name, value in (("q", q), ("v", v)):
        if is_concrete(value) and not np.all(np.isfinite(np.asarray(value))):
            raise ConfigurationError(f"cannot project a state whose {name} holds NaN or infinity onto the constraints")
    t = _time(t, q)

    def residual(q_):
        return system.constraints(q_, t)

    def not_done(state):
        q_, iteration = state
        return (jnp.max(jnp.abs(residual(q_)), initial=0.0) > tol) & (iteration < max_iterations)

    def newton_step(state):
        q_, iteration = state
        step = jnp.linalg.lstsq(constraint_jacobian(system, q_, t), residual(q_))[0]
        return q_ - step.reshape(q.shape), iteration + 1

    q_new, _ = jax.lax.while_loop(not_done, newton_step, (q, jnp.asarray(0)))
    converged = jnp.max(jnp.abs(residual(q_new)), initial=0.0) <= tol
    correction = jnp.linalg.lstsq(constraint_jacobian(system, q_new, t), velocity_constraint(system, q_new, v, t))[0]
    return q_new, v - correction.reshape(v.shape), converged


@eqx.filter_jit
def _manifold_residuals(system: AbstractMechanicalSystem, q: Array, v: Array, t: Array) -> tuple[Array, Array]:
    """``Φ`` and ``Φ̇`` of a batch of states, in one compiled call."""
    phi = jax.vmap(lambda q_: system.constraints(q_, t))(q)
    phi_dot = jax.vmap(lambda q_, v_: velocity_constraint(system, q_, v_, t))(q, v)
    return phi, phi_dot


def check_consistent_state(
    system: AbstractMechanicalSystem,
    q: Array,
    v: Array,
    t: ArrayLike = 0.0,
    *,
    tolerance: float = 1e-8,
) -> None:
    """Refuse initial states off the constraint manifold: raise :class:`ConstraintViolationError`.

    ``q`` and ``v`` may be one state or a batch ``(B, bodies, dim)``. mdann never projects a user's
    state silently; :func:`project_to_constraints` does it on request.
    """
    batch_q = jnp.asarray(q).reshape((-1,) + jnp.shape(q)[-2:])
    batch_v = jnp.asarray(v).reshape((-1,) + jnp.shape(v)[-2:])
    phi, phi_dot = _manifold_residuals(system, batch_q, batch_v, _time(t, batch_q))
    if phi.shape[-1] == 0:
        return
    for label, values in (("position", phi), ("velocity", phi_dot)):
        worst = np.abs(np.asarray(values)).max(axis=-1)
        bad = np.flatnonzero(~(worst <= tolerance))
        if bad.size:
            index = int(bad[0])
            raise ConstraintViolationError(
                f"initial state {index} violates the {label} constraints: max |residual| = {worst[index]:.3g} "
                f"> tolerance {tolerance:g} ({bad.size} of {worst.size} states affected); "
                "project it first with mdann.project_to_constraints(system, q0, v0)"
            )
