"""Benchmark: mdann's CLNN training step and evaluation rollouts against plain PyTorch + torchdiffeq.

The configuration of the original CLNN code: the 3-bob 3D coupled pendulum (paper protocol data),
batch 200 windows of C = 5, a 3×256 tanh MLP potential, per-body masses, float32, fixed-step RK4 on
the 0.01 s grid, AdamW + clipping. The PyTorch model below is the same network (its weights copied
from mdann's), the same KKT solve (Schur complement) and the same loss; its training loss at the first
step is checked against mdann's. Both run in this process on the same threads; each figure is the
median over ``--rounds`` interleaved rounds of the median of ``--repeats`` steps, after warm-up;
compilation is reported separately.

Also: the achieved GFLOP/s of each step (XLA's count of the compiled step's floating-point work)
against a measured f32 matrix-multiply peak, and the evaluation of 100 test rollouts of 15 s with
dopri5 (rtol 1e-6, atol 1e-9, float64) of the same CLNN: mdann's per-trajectory adaptive solve against
one batched torchdiffeq solve.

    pip install torch==2.13.0 torchdiffeq      # the CPU build; a benchmark-only dependency
    python benchmarks/torch_clnn.py [--repeats 10] [--threads 2] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from _record import append_result, median_seconds


def right_hand_side_flops(params, static, q, v) -> float:
    """XLA's count of the floating-point work of one batched right-hand-side evaluation and its
    gradient with respect to the parameters (the step's solver loop hides its trip count from XLA)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    def total_acceleration(p, q, v):
        model = eqx.combine(p, static)
        return jnp.sum(jax.vmap(lambda qi, vi: model.vector_field(0.0, (qi, vi))[1])(q, v))

    cost = jax.jit(jax.value_and_grad(total_acceleration)).lower(params, q, v).compile().cost_analysis()
    return float((cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"])


def torch_clnn(jax_model, system, torch):
    """A plain PyTorch CLNN with the weights of mdann's ``jax_model``."""
    nn = torch.nn

    class CLNN(nn.Module):
        def __init__(self):
            super().__init__()
            self.log_mass = nn.Parameter(torch.tensor(np.asarray(jax_model.mass.log_mass)))
            layers = []
            for layer in jax_model.potential.net.layers:
                linear = nn.Linear(layer.weight.shape[1], layer.weight.shape[0])
                linear.weight.data = torch.tensor(np.asarray(layer.weight))
                linear.bias.data = torch.tensor(np.asarray(layer.bias))
                layers.append(linear)
            self.layers = nn.ModuleList(layers)
            self.register_buffer("pivots", torch.tensor(np.asarray(system.pivots()), dtype=torch.float32))
            self.bodies, self.dim = self.pivots.shape

        def potential(self, q):
            h = q
            for layer in self.layers[:-1]:
                h = torch.tanh(layer(h))
            return self.layers[-1](h)

        def forward(self, t, z):
            n = self.bodies * self.dim
            q, v = z[:, :n], z[:, n:]
            with torch.enable_grad():
                if not q.requires_grad:
                    q = q.requires_grad_(True)
                force = -torch.autograd.grad(self.potential(q).sum(), q, create_graph=torch.is_grad_enabled() and self.training)[0]
            offsets = 2.0 * (q.view(-1, self.bodies, self.dim) - self.pivots)  # Φ_i = |q_i − p_i|² − ℓ²
            eye = torch.eye(self.bodies, dtype=z.dtype)
            jacobian = (offsets[:, :, None, :] * eye[None, :, :, None]).reshape(-1, self.bodies, n)
            curvature = 2.0 * (v.view(-1, self.bodies, self.dim) ** 2).sum(-1)  # Φ̇_q q̇
            inverse_mass = torch.exp(-self.log_mass).repeat_interleave(self.dim).to(z.dtype)
            schur = torch.einsum("bin,n,bjn->bij", jacobian, inverse_mass, jacobian)
            rhs = torch.einsum("bin,n,bn->bi", jacobian, inverse_mass, force) + curvature
            multipliers = torch.linalg.solve(schur, rhs)
            a = inverse_mass * (force - torch.einsum("bin,bi->bn", jacobian, multipliers))
            return torch.cat([v, a], dim=-1)

    return CLNN()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="steps per timing (median)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of all variants (median of medians)")
    parser.add_argument("--threads", type=int, default=2, help="PyTorch intra-op threads (XLA uses its own pool)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    import torch
    import torchdiffeq

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data, systems
    from mdann.metrics import evaluate
    from mdann.models import trainable_mask
    from mdann.rollout import RK4
    from mdann.train import Guard, TrainConfig, batch_indices, build_model, build_optimizer, make_step
    from mdann.windows import loss_scales, make_windows

    torch.set_num_threads(args.threads)
    system = systems.make_system("coupled-pendulum")
    with tempfile.TemporaryDirectory() as directory:
        dataset, _ = data.ensure_dataset(system, data.DatasetConfig(), directory)
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5)
    scales = loss_scales(dataset.train.q, dataset.train.v, "std")
    config = TrainConfig(model="clnn")
    model = build_model(config, dataset)

    # mdann
    params, static = eqx.partition(model, trainable_mask(model))
    optimizer = build_optimizer(config)
    step = make_step(optimizer, RK4(1))
    times = jnp.asarray(windows.times, jnp.float32)
    scale_q, scale_v = jnp.asarray(scales[0], jnp.float32), jnp.asarray(scales[1], jnp.float32)
    batches = [batch_indices(0, k, windows.count, config.batch) for k in range(args.repeats + 3)]
    jax_batches = [(jnp.asarray(windows.q[i], jnp.float32), jnp.asarray(windows.v[i], jnp.float32)) for i in batches]
    guard = Guard.fresh(1, jnp.float32)
    arguments = (params, static, optimizer.init(params), guard, jnp.asarray(0, jnp.int32), *jax_batches[0], times, scale_q, scale_v)
    started = time.perf_counter()
    compiled = step.lower(*arguments).compile()
    jax_compile = time.perf_counter() - started
    xla_default = step.lower(*arguments).compile(compiler_options=runtime.XLA_CPU_DEFAULTS)  # without mdann's XLA flags
    flops = 16 * right_hand_side_flops(params, static, jax_batches[0][0][:, 0], jax_batches[0][1][:, 0])  # RK4: 4 steps × 4 stages
    jax_first_loss = float(step(*arguments)[3])

    def jax_stepper(program):
        state = {"params": params, "opt": optimizer.init(params), "k": 0}

        def one_step():
            k = state["k"] % len(jax_batches)
            out = program(state["params"], static, state["opt"], guard, jnp.asarray(k, jnp.int32), *jax_batches[k], times, scale_q, scale_v)
            jax.block_until_ready(out)
            state["params"], state["opt"], state["k"] = out[0], out[1], state["k"] + 1

        for _ in range(2):
            one_step()
        return one_step

    jax_step, jax_step_xla_default = jax_stepper(compiled), jax_stepper(xla_default)


    # PyTorch + torchdiffeq
    net = torch_clnn(model, system, torch)
    torch_optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    t_grid = torch.tensor(np.asarray(windows.times), dtype=torch.float32)
    sq = torch.tensor(np.tile(scales[0].reshape(-1), 1), dtype=torch.float32)
    sv = torch.tensor(np.tile(scales[1].reshape(-1), 1), dtype=torch.float32)
    torch_batches = [
        (torch.tensor(windows.q[i], dtype=torch.float32).flatten(2), torch.tensor(windows.v[i], dtype=torch.float32).flatten(2)) for i in batches
    ]

    def torch_loss(k: int):
        q, v = torch_batches[k % len(torch_batches)]
        z0 = torch.cat([q[:, 0], v[:, 0]], dim=-1)
        z = torchdiffeq.odeint(net, z0, t_grid, method="rk4").transpose(0, 1)  # (batch, C, 2n)
        n = q.shape[-1]
        error_q = (((z[..., :n] - q) / sq) ** 2).mean(dim=(1, 2))
        error_v = (((z[..., n:] - v) / sv) ** 2).mean(dim=(1, 2))
        return (0.5 * (error_q + error_v)).mean()

    torch_first_loss = float(torch_loss(0).detach())
    counter = {"k": 0}

    def torch_step():
        torch_optimizer.zero_grad()
        loss = torch_loss(counter["k"])
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), config.clip)
        torch_optimizer.step()
        counter["k"] += 1

    started = time.perf_counter()
    torch_step()
    torch_first = time.perf_counter() - started
    torch_step()

    # interleaved rounds, so that drifts of a shared machine hit every variant alike
    rounds: dict[str, list[float]] = {"jax": [], "jax_xla_default": [], "torch": [], "torch1": []}
    for _ in range(args.rounds):
        rounds["jax"].append(median_seconds(jax_step, args.repeats))
        rounds["jax_xla_default"].append(median_seconds(jax_step_xla_default, args.repeats))
        rounds["torch"].append(median_seconds(torch_step, args.repeats))
        torch.set_num_threads(1)
        rounds["torch1"].append(median_seconds(torch_step, args.repeats))
        torch.set_num_threads(args.threads)
    jax_seconds, jax_xla_default_seconds, torch_seconds, torch_one_thread = (
        float(np.median(rounds[k])) for k in ("jax", "jax_xla_default", "torch", "torch1")
    )

    # matrix-multiply peak (f32, 2048²)
    a = jnp.ones((2048, 2048), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    jax.block_until_ready(matmul(a))
    jax_peak = 2 * 2048**3 / median_seconds(lambda: jax.block_until_ready(matmul(a)), 5) / 1e9
    b = torch.ones((2048, 2048))
    torch_peak = 2 * 2048**3 / median_seconds(lambda: b @ b, 5) / 1e9

    # evaluation: 100 test rollouts of 15 s, dopri5 1e-6 / 1e-9, float64, the same (untrained) CLNN
    started = time.perf_counter()
    jax_metrics = evaluate(model, dataset)[0].to_json()
    jax_eval_first = time.perf_counter() - started
    started = time.perf_counter()
    evaluate(model, dataset)
    jax_eval = time.perf_counter() - started
    net64 = torch_clnn(model, system, torch).double().eval()
    test = dataset.test
    z0 = torch.tensor(np.concatenate([test.q[:, 0].reshape(len(test.q), -1), test.v[:, 0].reshape(len(test.q), -1)], axis=-1))
    grid = torch.tensor(test.t)
    started = time.perf_counter()
    with torch.no_grad():
        z = torchdiffeq.odeint(net64, z0, grid, method="dopri5", rtol=1e-6, atol=1e-9)
    torch_eval = time.perf_counter() - started
    n = test.q[0, 0].size
    torch_mse_q = float(((z.transpose(0, 1)[..., :n].numpy() - test.q.reshape(*test.q.shape[:2], -1)) ** 2).mean(-1)[:, 1:].mean())

    lines = [
        f"CLNN on the coupled pendulum, batch {config.batch}, C = 5, f32, RK4 on the grid; PyTorch threads {args.threads}; "
        f"first-step loss mdann {jax_first_loss:.6e}, PyTorch {torch_first_loss:.6e} (same weights; torchdiffeq's RK4 is the 3/8 rule).",
        "",
        "| training step | ms (median) | ratio to PyTorch | GFLOP/s | compile / first step s |",
        "|---|---|---|---|---|",
        f"| mdann (JAX) | {1e3 * jax_seconds:.1f} | {jax_seconds / torch_seconds:.2f} | {flops / jax_seconds / 1e9:.1f} | {jax_compile:.1f} |",
        f"| mdann without its XLA flags (XLA's default fusions) | {1e3 * jax_xla_default_seconds:.1f} | {jax_xla_default_seconds / torch_seconds:.2f} "
        f"| {flops / jax_xla_default_seconds / 1e9:.1f} | |",
        f"| PyTorch + torchdiffeq, {args.threads} threads | {1e3 * torch_seconds:.1f} | 1.00 | {flops / torch_seconds / 1e9:.1f} | {torch_first:.1f} |",
        f"| PyTorch + torchdiffeq, 1 thread | {1e3 * torch_one_thread:.1f} | {torch_one_thread / torch_seconds:.2f} | {flops / torch_one_thread / 1e9:.1f} | |",
        "",
        f"Work per step: {flops / 1e9:.2f} GFLOP (16 right-hand sides with their gradient, XLA's count). Matrix-multiply peak (f32 2048²): JAX {jax_peak:.0f} GFLOP/s, "
        f"PyTorch ({args.threads} threads) {torch_peak:.0f} GFLOP/s.",
        "",
        "| evaluation: 100 rollouts of 15 s, dopri5 1e-6/1e-9, f64 | s | MSE_q (untrained CLNN) |",
        "|---|---|---|",
        f"| mdann, first call (compilation included) | {jax_eval_first:.1f} | {jax_metrics['mse_q']['mean']:.4g} |",
        f"| mdann, second call | {jax_eval:.1f} | |",
        f"| torchdiffeq, one batched solve | {torch_eval:.1f} | {torch_mse_q:.4g} |",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("CLNN against PyTorch + torchdiffeq", text, sys.argv)


if __name__ == "__main__":
    main()
