"""Control of the scissor mast's deployment (paper §4.3; the Systems page of the documentation).

:func:`exact_inverse_dynamics` prescribes the top level's ascent as a time-dependent *driving
constraint*, integrates the now fully determined DAE on the shared dynamics core until the scissor
rods reach 90° (an event), and recovers the pull ``u(t)`` from the driving constraint's Lagrange
multiplier: the driving force ``−e_z λ_d`` and the actuators' ``B u`` must do the same work along the
mechanism's one free direction ``q̇``, so ``u = −λ_d (e_z·q̇) / (B·q̇)``.

:func:`learn_control` trains a network ``u_θ(t)`` through the simulated DAE (no driving constraint)
so that the top rises at the prescribed speed; :func:`deploy` simulates any control forward to full
extension and reports it like the exact one.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from mdann._memory import require_memory
from mdann._version import __version__
from mdann.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    deserialise_leaves,
    load_checkpoint,
    read_checkpoint_header,
    read_weights_file,
    save_checkpoint,
    write_weights_file,
)
from mdann.errors import ConfigurationError, MdannError
from mdann.mechanics import (
    AbstractKKTSolver,
    Baumgarte,
    accelerations_and_multipliers,
    choose_kkt_solver,
    constraint_curvature,
    constraint_jacobian,
    kkt_solution,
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


def _max_violations(mechanism: ScissorMast, t, q, v, a, kinematics: tuple[Array, Array] | None = None) -> tuple[Array, Array, Array]:
    """Max-abs over all mechanism rows of ``Φ``, ``Φ̇ = Φ_q q̇`` and the true ``Φ̈ = Φ_q q̈ + γ`` at one state;
    ``kinematics`` is ``(Φ_q, γ)`` of those rows when the caller already has them."""
    jacobian, curvature = kinematics if kinematics is not None else (constraint_jacobian(mechanism, q, t), constraint_curvature(mechanism, q, v, t))
    phi_ddot = jacobian @ a.reshape(-1) + curvature
    return (
        jnp.max(jnp.abs(mechanism.constraints(q, t))),
        jnp.max(jnp.abs(jacobian @ v.reshape(-1))),
        jnp.max(jnp.abs(phi_ddot)),
    )


@eqx.filter_jit
def _sample_quantities(driven: ScissorMast, mechanism: ScissorMast, kkt: AbstractKKTSolver, stabilization, t, q, v):
    """Per sample: the pull from the driving multiplier, the same pull by power balance, and the
    mechanism's violations at position, velocity and acceleration level."""
    directions = driven.base_force_directions(q.dtype)
    load = driven.load_force(q.dtype)

    def one(t_, q_, v_):
        a, multipliers, jacobian, curvature = kkt_solution(driven, q_, v_, t_, kkt=kkt, stabilization=stabilization)
        flat_v = v_.reshape(-1)
        pull_work = directions.reshape(-1) @ flat_v
        u = -multipliers[-1] * v_[4 * driven.units, 2] / pull_work
        mass_times_a = (driven.mass[:, None] * a).reshape(-1) if driven.mass.ndim == 1 else driven.mass @ a.reshape(-1)
        u_power = (flat_v @ mass_times_a - load.reshape(-1) @ flat_v) / pull_work
        mechanism_rows = (jacobian[:-1], curvature[:-1])  # the driving constraint is the last row
        return (u, u_power, *_max_violations(mechanism, t_, q_, v_, a, mechanism_rows))

    return _map_in_chunks(lambda sample: one(*sample), (t, q, v), chunk=64)  # bounded memory: C × N Jacobians


def _map_in_chunks(function, samples, *, chunk: int):
    """``lax.map(function, samples, batch_size=chunk)`` without its separate remainder batch: the
    samples are padded with copies of the last one to a whole number of chunks, so that one batched
    LAPACK factorization runs at a time. (jaxlib 0.10's batched LAPACK kernels wait on the XLA:CPU
    thread pool they run on; two at once, such as lax.map's last chunk beside its loop, can leave
    every pool thread waiting: a hang seen in ``exact_inverse_dynamics`` on a 2-core machine.)"""
    count = jax.tree_util.tree_leaves(samples)[0].shape[0]
    padded = -(-count // chunk) * chunk
    pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - count, axis=0)]) if padded > count else x  # noqa: E731
    chunked = jax.tree_util.tree_map(lambda x: pad(x).reshape((padded // chunk, chunk) + x.shape[1:]), samples)
    outputs = jax.lax.map(jax.vmap(function), chunked)
    return jax.tree_util.tree_map(lambda y: y.reshape((padded,) + y.shape[2:])[:count], outputs)


def exact_inverse_dynamics(
    mast: ScissorMast,
    *,
    dt: float = 0.1,
    solver: str = "dopri8",
    rtol: float = 1e-12,
    atol: float = 1e-14,
    stabilization: Baumgarte | None = None,
    max_memory: str | None = None,
) -> Deployment:
    """The pull ``u(t)`` that makes the top level rise at ``mast.speed`` from the folded state to
    full extension, by inverse dynamics through the KKT system (see the module docstring).

    ``dt`` is the output spacing (0.1 s); the deployment ends at the event, located
    to solver tolerance, whose state is the last sample.
    Default: Dopri8 at rtol 1e-12 / atol 1e-14 without stabilization. With the driving constraint the
    motion is smooth and fully determined, the solver takes a few dozen steps, and the drift stays
    below 1e-10 on every row; Baumgarte stabilization (``stabilization=Baumgarte(5, 5)``, the first
    reconstruction's choice) makes the equations stiffer and needs ten times the steps for the same accuracy.
    """
    require_float64("mast inverse dynamics")
    if not (dt > 0 and np.isfinite(dt)):
        raise ConfigurationError(f"dt must be positive and finite, got {dt!r}")
    horizon = 1.5 * mast.deployment_time + 1.0  # the event ends the solve well before
    require_deployment_memory(mast, horizon, dt, max_memory)
    driven = _driven(mast)
    q0, v0 = mast.initial_state()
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


# --------------------------------------------------------------------------------------------------
# Learned control (the paper's use of the method): u_θ(t) trained through the differentiable DAE


class ControlNetwork(eqx.Module):
    """``u_θ(t) = unit · Σ_k N_k(α_k t / horizon)``: parallel residual tanh subnetworks on radially
    scaled time (MscaleDNN style; ``scales=(1,)`` is a plain network). ``unit`` (N) and ``horizon``
    (s) only make the network's input and output of order one; they are fixed, not learned."""

    subnets: tuple
    scales: tuple[float, ...] = eqx.field(static=True)
    horizon: float = eqx.field(static=True)
    unit: float = eqx.field(static=True)

    def __init__(self, horizon: float, unit: float, *, width: int = 32, depth: int = 2, scales=(1.0,), key):
        from mdann.models.nets import ResidualSubnet

        if not scales or any(not (s > 0) for s in scales):
            raise ConfigurationError(f"scales must be positive numbers, got {scales!r}")
        keys = jax.random.split(key, len(scales))
        subnets = [ResidualSubnet(1, width, depth, key=k, dtype=jnp.float64) for k in keys]
        # zero output layers: training starts from "no pull" (random outputs of order `unit` would
        # throw the mast into singular configurations before the first step)
        self.subnets = tuple(
            eqx.tree_at(lambda net: (net.layers[-1].weight, net.layers[-1].bias), net,
                        (jnp.zeros_like(net.layers[-1].weight), jnp.zeros_like(net.layers[-1].bias)))
            for net in subnets
        )
        self.scales = tuple(float(s) for s in scales)
        self.horizon = float(horizon)
        self.unit = float(unit)

    def __call__(self, t: Array) -> Array:
        tau = jnp.reshape(t / self.horizon, (1,))
        return self.unit * sum(net(scale * tau) for scale, net in zip(self.scales, self.subnets))


TRAINING_MAX_STEPS = 4096  # a control that wrecks the mast fails fast (a non-finite loss), not slowly


def _controlled(mast: ScissorMast, control) -> ScissorMast:
    return ScissorMast(**mast.parameters(), control=control)


SAMPLINGS = ("uniform", "chebyshev")


def training_times(deployment_time: float, samples: int, sampling: str = "uniform") -> Array:
    """The times at which the learned control's speed is scored on ``[0, T]``: uniform, or Chebyshev
    points (denser towards both ends). With uniform samples the worst speed error of a trained control
    sits in the last 0.15 s before full extension; Chebyshev points lower it (benchmarks/RESULTS.md)."""
    if sampling not in SAMPLINGS:
        raise ConfigurationError(f"sampling must be one of {', '.join(SAMPLINGS)}, got {sampling!r}")
    if sampling == "uniform":
        return jnp.linspace(0.0, deployment_time, samples)
    return 0.5 * deployment_time * (1.0 - jnp.cos(jnp.pi * jnp.linspace(0.0, 1.0, samples)))


def _speed_loss(params, static, mast: ScissorMast, kkt: AbstractKKTSolver, q0, v0, ts, rtol: float, atol: float):
    """Mean squared relative error of the top corners' vertical speed on ``ts`` (the mast moves only
    under ``u_θ`` and the load; no driving constraint)."""
    network = eqx.combine(params, static)
    solution = simulate(
        _controlled(mast, network), q0, v0, ts, kkt=kkt, rtol=rtol, atol=atol, initial_tolerance=None, max_steps=TRAINING_MAX_STEPS
    )
    speed = solution.v[:, 4 * mast.units :, 2]
    return jnp.mean((speed / mast.speed - 1.0) ** 2)


@dataclasses.dataclass
class ControlTraining:
    """A trained control network, its loss history (every 10th step: ``phase``, ``adam`` or ``lbfgs``,
    ``step``, ``loss``, ``seconds`` and for L-BFGS the step's ``linesearch_steps``), the seconds
    its training took and the training's ``settings`` (the mast's parameters, the network's shape,
    the steps, the seed, the tolerances): what :func:`save_control` keeps beside the weights."""

    network: ControlNetwork
    history: list[dict[str, Any]]
    seconds: float
    settings: dict[str, Any]

    @property
    def mast(self) -> ScissorMast:
        """The (uncontrolled) mast the network was trained for."""
        return ScissorMast(**self.settings["mast"])


CONTROL_FORMAT = "mdann-control"  # a learned mast control's weights-only file (save_control)
CONTROL_VERSION = 1


def save_control(path: str | Path, training: ControlTraining) -> dict[str, Any]:
    """Write ``training``'s network to ``path`` without the optimizer state: a JSON header line (its
    settings, loss history and training seconds, the SHA-256 of the arrays) and the network's Equinox
    leaves, atomically. :func:`load_control` reads it back. Returns the header."""
    header = {"format": CONTROL_FORMAT, "format_version": CONTROL_VERSION, "settings": training.settings,
              "history": training.history, "training_seconds": round(training.seconds, 2), "mdann": __version__}
    return write_weights_file(Path(path), header, eqx.filter(training.network, eqx.is_inexact_array))


def load_control(path: str | Path) -> ControlTraining:
    """The learned control that :func:`save_control` wrote to ``path``, rebuilt from its settings and
    checked against its SHA-256: deploy ``training.network`` on ``training.mast`` without training."""
    path = Path(path)
    header, leaves = read_weights_file(path, CONTROL_FORMAT, CONTROL_VERSION, "mast control file",
                                       "give the mast control file written when the training ended")
    params, static = eqx.partition(_initial_network(header["settings"]), eqx.is_inexact_array)
    params = deserialise_leaves(path, leaves, params)
    return ControlTraining(network=eqx.combine(params, static), history=header["history"], seconds=float(header["training_seconds"]),
                           settings=header["settings"])


CONTROL_CHECKPOINT_KIND = "mast-control"
PHASES = ("adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class _Progress:
    """Where a control training stands: ``done`` steps of ``phase`` finished, with their parameters
    and optimizer state (one object, so that an interrupt sees the old or the new state, never a mix)."""

    phase: str
    done: int
    params: Any
    state: Any


def _save_control_checkpoint(path: Path, config: dict[str, Any], progress: _Progress, history: list[dict[str, Any]], seconds: float) -> None:
    header = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, "kind": CONTROL_CHECKPOINT_KIND,
              "config": config, "phase": progress.phase, "done": progress.done, "history": history, "seconds": seconds}
    save_checkpoint(path, header, progress.params, progress.state)


def _resumed_control(path: Path, config: dict[str, Any], params, initial_states: dict[str, Any]) -> tuple[_Progress, list, float] | None:
    """The progress, history and seconds of the control checkpoint at ``path`` (``None`` if there is
    none); an error if it holds another training."""
    if not path.exists():
        return None
    header = read_checkpoint_header(path)
    if header.get("kind") != CONTROL_CHECKPOINT_KIND or header.get("phase") not in PHASES:
        raise MdannError(f"{path} is not the checkpoint of a mast control training")
    recorded = header.get("config") or {}
    if recorded != config:
        differing = sorted(key for key in {*config, *recorded} if recorded.get(key) != config.get(key))
        raise MdannError(f"{path} holds a control training with other settings ({', '.join(differing)}); "
                         "remove it to start afresh, or train with its settings to resume it")
    _, params, state = load_checkpoint(path, params, initial_states[header["phase"]])
    return _Progress(header["phase"], int(header["done"]), params, state), list(header["history"]), float(header["seconds"])


@dataclasses.dataclass(frozen=True)
class _ControlProgram:
    """What a control training with given settings needs: the initial network split into trainable
    ``params`` and ``static`` parts, each phase's initial optimizer state and its compiled step."""

    params: Any
    static: Any
    initial_states: dict[str, Any]
    steps: dict[str, Callable]


def _initial_network(settings: dict[str, Any]) -> ControlNetwork:
    """The untrained network of a control training with ``settings`` (deterministic in its seed)."""
    mast = ScissorMast(**settings["mast"])
    return ControlNetwork(mast.deployment_time, 100.0 * mast.units, width=settings["width"], depth=settings["depth"],
                          scales=tuple(settings["scales"]), key=jax.random.PRNGKey(settings["seed"]))


@functools.lru_cache(maxsize=4)
def _control_program(settings: str) -> _ControlProgram:
    """The program of the control training whose settings are the JSON ``settings``; cached, so that a
    resumed or repeated training in the same process does not compile its steps again."""
    config = json.loads(settings)
    mast = ScissorMast(**config["mast"])
    free = _mechanism(mast)
    q0, v0 = mast.initial_state()
    kkt = choose_kkt_solver(free, q0)
    ts = training_times(mast.deployment_time, config["samples"], config["sampling"])
    params, static = eqx.partition(_initial_network(config), eqx.is_inexact_array)

    def loss(p):
        return _speed_loss(p, static, free, kkt, q0, v0, ts, config["rtol"], config["atol"])

    adam = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(optax.cosine_decay_schedule(config["lr"], max(config["adam_steps"], 1))))

    @eqx.filter_jit
    def adam_step(p, state):
        value, grad = jax.value_and_grad(loss)(p)
        updates, state = adam.update(grad, state, p)
        return eqx.apply_updates(p, updates), state, value

    lbfgs = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    @eqx.filter_jit
    def lbfgs_step(p, state):
        value, grad = value_and_grad(p, state=state)
        updates, state = lbfgs.update(grad, state, p, value=value, grad=grad, value_fn=loss)
        return eqx.apply_updates(p, updates), state, value

    # L-BFGS starts from the state of the untrained network, as it always has (its first update has no memory)
    return _ControlProgram(params, static, {"adam": adam.init(params), "lbfgs": lbfgs.init(params)}, {"adam": adam_step, "lbfgs": lbfgs_step})


def learn_control(
    mast: ScissorMast,
    *,
    width: int = 32,
    depth: int = 2,
    scales: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0),
    adam_steps: int = 300,
    lbfgs_steps: int = 800,
    lr: float = 3e-3,
    samples: int = 72,
    sampling: str = "uniform",
    seed: int = 0,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    report=None,
    checkpoint: str | Path | None = None,
) -> ControlTraining:
    """Train ``u_θ(t)`` by gradient descent through the simulated DAE so that the top rises at
    ``mast.speed`` over the deployment time: Adam (cosine schedule, clipping) to get close, then
    L-BFGS, whose curvature model suits this nearly quadratic, badly scaled problem. The mast starts
    from its folded, rising initial state; there is no driving constraint.

    With ``checkpoint`` (a file path) the network and optimizer state are written there atomically
    every 10 steps, at the end and on an interrupt (Ctrl-C, SIGTERM); a later call with the same
    settings resumes from it and ends where an uninterrupted training would."""
    require_float64("learned mast control")
    for name, value in (("adam_steps", adam_steps), ("lbfgs_steps", lbfgs_steps), ("samples", samples)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (2 if name == "samples" else 0):
            raise ConfigurationError(f"{name} must be {'an integer ≥ 2' if name == 'samples' else 'a non-negative integer'}, got {value!r}")
    settings = json.dumps({
        "mast": mast.parameters(), "width": width, "depth": depth, "scales": [float(s) for s in scales],
        "adam_steps": adam_steps, "lbfgs_steps": lbfgs_steps, "lr": lr, "samples": samples, "sampling": sampling, "seed": seed,
        "rtol": rtol, "atol": atol,
    }, sort_keys=True)
    config = json.loads(settings)
    program = _control_program(settings)
    params, static, initial_states = program.params, program.static, program.initial_states
    phases = {"adam": (adam_steps, program.steps["adam"]), "lbfgs": (lbfgs_steps, program.steps["lbfgs"])}
    path = None if checkpoint is None else Path(checkpoint)
    resumed = None if path is None else _resumed_control(path, config, params, initial_states)
    progress, history, spent = resumed or (_Progress("adam", 0, params, initial_states["adam"]), [], 0.0)
    started = time.perf_counter() - spent

    def save() -> None:
        if path is not None:
            _save_control_checkpoint(path, config, progress, history, round(time.perf_counter() - started, 2))

    try:
        for phase in PHASES[PHASES.index(progress.phase):]:
            steps, step = phases[phase]
            if phase != progress.phase:
                progress = _Progress(phase, 0, progress.params, initial_states[phase])
            for index in range(progress.done, steps):
                new_params, new_state, value = step(progress.params, progress.state)
                value = float(value)
                if not np.isfinite(value):
                    raise ConfigurationError(f"the control training diverged ({phase} step {index}); lower --lr")
                progress = _Progress(phase, index + 1, new_params, new_state)
                if index % 10 == 0 or index == steps - 1:
                    record = {"phase": phase, "step": index, "loss": value, "seconds": round(time.perf_counter() - started, 2)}
                    if phase == "lbfgs":  # a step whose line search struggles costs this many loss evaluations
                        record["linesearch_steps"] = int(optax.tree.get(new_state, "num_linesearch_steps"))
                    history.append(record)
                    save()
                    if report is not None:
                        report(history[-1])
    except KeyboardInterrupt:
        save()
        raise
    return ControlTraining(network=eqx.combine(progress.params, static), history=history, seconds=time.perf_counter() - started,
                           settings=config)


@eqx.filter_jit
def _forward_quantities(system: ScissorMast, mechanism: ScissorMast, kkt: AbstractKKTSolver, t, q, v):
    """Per sample of a forward (controlled, undriven) deployment: the pull and the violations."""

    def one(t_, q_, v_):
        a, _ = accelerations_and_multipliers(system, q_, v_, t_, kkt=kkt)
        return (system.control(t_), *_max_violations(mechanism, t_, q_, v_, a))

    return _map_in_chunks(lambda sample: one(*sample), (t, q, v), chunk=64)


def require_deployment_memory(mast: ScissorMast, horizon: float, dt: float, max_memory: str | None = None) -> None:
    """Refuse a deployment whose saved samples would not fit in memory (see :mod:`mdann._memory`):
    per output sample the state, the control and three constraint residual vectors, float64, about
    three times over (the solution, the per-sample quantities, their NumPy copies), plus the dense
    KKT matrix of one step."""
    coordinates = 3 * mast.nodes
    rows = jax.eval_shape(mast.constraints, jax.ShapeDtypeStruct((mast.nodes, 3), jnp.float64), 0.0).shape[0]
    samples = int(horizon / dt) + 2
    estimate = 3 * samples * 8 * (2 * coordinates + 3 * rows + 2) + 8 * 4 * (coordinates + rows) ** 2
    require_memory(f"the deployment ({samples:,} samples of {coordinates} coordinates)", estimate, max_memory)


def deploy(mast: ScissorMast, control, *, label: str = "learned", dt: float = 0.1, rtol: float = 1e-10, atol: float = 1e-12,
           solver: str = "dopri8", max_memory: str | None = None) -> Deployment:
    """Simulate the mast forward under ``control`` (no driving constraint) from the folded state until
    full extension (the event) with ``solver`` at ``rtol``/``atol`` (the paper's is dopri5 at 1e-6 /
    1e-9), and report it like the exact inverse dynamics."""
    require_float64("mast deployment")
    if not (dt > 0 and np.isfinite(dt)):
        raise ConfigurationError(f"dt must be positive and finite, got {dt!r}")
    require_deployment_memory(mast, 2.0 * mast.deployment_time, dt, max_memory)
    system = _controlled(mast, control)
    mechanism = _mechanism(mast)
    q0, v0 = mast.initial_state()
    kkt = choose_kkt_solver(mechanism, q0)
    ts = jnp.arange(0.0, 2.0 * mast.deployment_time + dt / 2, dt)
    started = time.perf_counter()
    solution = simulate(system, q0, v0, ts, solver=solver, kkt=kkt, rtol=rtol, atol=atol, event=mast.deployment_event)
    u, phi, phi_dot, phi_ddot = _forward_quantities(system, mechanism, kkt, solution.t, solution.q, solution.v)
    u = np.asarray(u)
    details: dict[str, Any] = {"solver": f"{solver} rtol {rtol:g} atol {atol:g}", "stabilization": None, "kkt": type(kkt).__name__,
                               "independent_rows": len(getattr(kkt, "rows", ())) or None, "solver_steps": int(solution.num_steps)}
    if not mast.consistent_mass:
        details["max_abs_u_error_closed_form"] = float(np.abs(u - np.asarray(jax.vmap(mast.closed_form_control)(solution.t))).max())
    return Deployment(
        mast=mast, control=label, t=np.asarray(solution.t), u=u, q=np.asarray(solution.q), v=np.asarray(solution.v),
        position_violation=np.asarray(phi), velocity_violation=np.asarray(phi_dot), acceleration_violation=np.asarray(phi_ddot),
        deployment_time=float(solution.event_time), wall_seconds=time.perf_counter() - started, details=details,
    )


__all__ = ["ControlNetwork", "ControlTraining", "Deployment", "deploy", "exact_inverse_dynamics", "learn_control", "load_control", "save_control"]
