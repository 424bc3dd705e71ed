"""The paper's figures as PNG files (matplotlib, no display needed).

- :func:`trajectory_figure`: ground truth beside each method on one test trajectory (paper Fig. 3, 5);
- :func:`accumulated_error_figure`: accumulated and instantaneous MSE of position and energy over
  time on log axes (Fig. 4, 6);
- :func:`stiffness_figure`: box plots of per-trajectory MSE_E (and MSE_q) against m2 (Fig. 7);
- :func:`training_loss_figure`: each method's training loss against the step (not in the paper).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mdann.catalog import EXTRA_EVALUATIONS, LABELS

COLORS = {"node": "tab:orange", "mechanics-nn": "tab:green", "clnn": "tab:blue", "mdann": "tab:red", "truth": "black", "exact": "0.35"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> None:
    import io

    from mdann import _io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=130, bbox_inches="tight")
    _io.atomic_write_bytes(path, buffer.getvalue())


def trajectory_figure(
    t: np.ndarray, truth_q: np.ndarray, predictions: Mapping[str, np.ndarray], path: Path, *, title: str, path_horizon: float = 5.0,
    masses: np.ndarray | None = None,
) -> None:
    """Top row: the bobs' paths in the vertical plane over the first ``path_horizon`` seconds, truth
    and each method (truth repeated in grey under each method), to scale unless one extent is more
    than three times the other. Bottom row: the height of the heaviest bob (of ``masses``, per body;
    the last bob without them), which carries most of the energy error, over the whole horizon, truth
    against the method, on the range of the true height. ``truth_q``/predictions: ``(samples, bodies, dim)``."""
    plt = _pyplot()
    methods = list(predictions)
    columns = 1 + len(methods)
    figure, axes = plt.subplots(2, columns, figsize=(3.2 * columns, 6.4), squeeze=False)
    vertical = truth_q.shape[-1] - 1
    short = t <= path_horizon + 1e-9
    lows, highs = truth_q[short].min(axis=(0, 1)), truth_q[short].max(axis=(0, 1))
    extent = highs - lows
    to_scale = max(extent[0], extent[vertical]) <= 3 * min(extent[0], extent[vertical])
    margin = np.full_like(extent, 0.15 * extent.max()) if to_scale else 0.15 * extent  # per axis when not to scale
    margin = np.maximum(margin, 1e-3 * extent.max() + 1e-12)
    shown = truth_q.shape[1] - 1 if masses is None else int(len(masses) - 1 - np.argmax(np.asarray(masses)[::-1]))  # last of the heaviest
    shown_label = f"bob {shown + 1}" + ("" if masses is None else f" ({float(masses[shown]):g} kg)")
    height = truth_q[:, shown, vertical]  # the bottom row's own range: the shown bob's over the whole horizon
    height_margin = max(0.15 * float(np.ptp(height)), 1e-3 * float(extent.max()) + 1e-12)
    height_limits = (float(height.min()) - height_margin, float(height.max()) + height_margin)
    markers = ("o", "s", "^", "D", "v")

    def paths(axis, q, color, alpha, label_bodies):
        for body in range(q.shape[1]):
            axis.plot(q[short, body, 0], q[short, body, vertical], color=color, alpha=alpha, lw=0.9,
                      marker=markers[body % len(markers)], markevery=max(1, int(short.sum()) // 8), ms=3,
                      label=f"bob {body + 1}" if label_bodies else None)

    for column, name in enumerate(["truth", *methods]):
        axis = axes[0, column]
        if name != "truth":
            paths(axis, truth_q, "0.75", 1.0, False)
        q = truth_q if name == "truth" else np.asarray(predictions[name])
        paths(axis, np.clip(q, lows - 10 * margin, highs + 10 * margin), COLORS.get(name, "tab:purple"), 0.9, column == 0)
        axis.set_xlim(lows[0] - margin[0], highs[0] + margin[0])
        axis.set_ylim(lows[vertical] - margin[vertical], highs[vertical] + margin[vertical])
        axis.set_title(f"{LABELS.get(name, name)} (first {path_horizon:g} s)", fontsize=9)
        axis.set_xlabel("x (m)")
        axis.set_ylabel(f"{'z' if vertical == 2 else 'y'} (m)")
        if to_scale:  # true proportions unless they would flatten the paths to a line
            axis.set_aspect("equal", adjustable="box")
        if column == 0:
            axis.legend(fontsize=7, loc="best")
        lower = axes[1, column]
        lower.plot(t, truth_q[:, shown, vertical], color="black", lw=0.8, label="ground truth")
        if name != "truth":
            lower.plot(t, np.clip(q[:, shown, vertical], height_limits[0] - 10 * height_margin, height_limits[1] + 10 * height_margin),
                       color=COLORS.get(name, "tab:purple"), lw=0.8, alpha=0.9, label=LABELS.get(name, name))
        lower.set_ylim(*height_limits)
        lower.set_xlabel("t (s)")
        lower.set_ylabel(f"{shown_label} height (m)")
        lower.legend(fontsize=7, loc="lower left")
    figure.suptitle(title if to_scale else f"{title} (paths not to scale)", fontsize=11)
    figure.tight_layout()
    _save(figure, path)
    plt.close(figure)


def accumulated_error_figure(
    curves: Mapping[str, Mapping[str, np.ndarray]], path: Path, *, title: str,
    tight_curves: Mapping[str, Mapping[str, np.ndarray]] | None = None, solver_labels: tuple[str, str] = ("", ""),
) -> None:
    """Accumulated MSE ``A(t) = mean_{t' ≤ t} ē(t')`` (solid; ``A(15 s)`` is the table value) and the
    instantaneous mean ``ē(t)`` (faint), position and energy, log y-axis; the entry ``"exact"`` (the
    exact dynamics through the same solver) is dashed. With ``tight_curves`` (the same rollouts by
    the tight solver) a second row shows them: only there is the exact dynamics' floor far enough
    below the methods for the curves to show a method's own error. ``solver_labels`` names the two rows' solvers."""
    plt = _pyplot()
    rows = [(curves, solver_labels[0])] + ([(tight_curves, solver_labels[1])] if tight_curves else [])
    figure, axes = plt.subplots(len(rows), 2, figsize=(11, 4 * len(rows)), squeeze=False)
    for row, (row_curves, solver) in enumerate(rows):
        _accumulated_error_row(axes[row], row_curves, solver)
    figure.suptitle(title, fontsize=11)
    figure.tight_layout()
    _save(figure, path)
    plt.close(figure)


def _accumulated_error_row(axes, curves: Mapping[str, Mapping[str, np.ndarray]], solver: str) -> None:
    for axis, key, unit in ((axes[0], "q", "position MSE (m²)"), (axes[1], "e", "energy MSE (J²)")):
        for name, curve in curves.items():
            color = COLORS.get(name, "tab:purple")
            t = np.asarray(curve["t"])
            instantaneous = np.where(np.asarray(curve[f"mse_{key}"]) > 0, curve[f"mse_{key}"], np.nan)
            accumulated = np.where(np.asarray(curve[f"accumulated_mse_{key}"]) > 0, curve[f"accumulated_mse_{key}"], np.nan)
            style = "--" if name == "exact" else "-"  # the evaluation solver's own error: a floor, not a method
            axis.plot(t, instantaneous, color=color, lw=0.6, alpha=0.3, ls=style)
            axis.plot(t, accumulated, color=color, lw=1.6, label=LABELS.get(name, name), ls=style)
        axis.set_yscale("log")
        axis.set_xlabel("t (s)")
        axis.set_ylabel(unit)
        axis.grid(True, which="major", alpha=0.3)
        if solver:
            axis.set_title(f"rolled out with {solver}", fontsize=9)
    axes[0].legend(title="accumulated (solid), instantaneous (faint)", fontsize=8, title_fontsize=8)


def training_loss_figure(
    panels: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    path: Path,
    *,
    title: str,
    unfinished: Mapping[str, Collection[str]] | None = None,
) -> None:
    """The training loss against the optimizer step, one line per method and one panel per entry of
    ``panels`` (``{panel title: {method: (steps, losses)}}``; one panel for a table, one per value of a
    sweep), log y-axis. Non-finite losses (skipped steps) are left out. The methods of ``unfinished``
    (panel title -> methods) have no finished model yet: their legend says so, with the last logged step."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for axis, (panel, histories) in zip(axes[0], panels.items()):
        for name, (steps, losses) in histories.items():
            steps, losses = np.asarray(steps, dtype=float), np.asarray(losses, dtype=float)
            shown = np.isfinite(losses) & (losses > 0)
            label = LABELS.get(name, name)
            if unfinished is not None and name in unfinished.get(panel, ()) and steps.size:
                label = f"{label} (unfinished, to step {steps[-1]:.0f})"
            axis.plot(steps[shown], losses[shown], color=COLORS.get(name, "tab:purple"), lw=1.2, label=label)
        axis.set_yscale("log")
        axis.set_xlabel("optimizer step")
        axis.set_ylabel("training loss (scaled window MSE)")
        axis.set_title(panel, fontsize=9)
        axis.grid(True, which="major", alpha=0.3)
        axis.legend(fontsize=7)  # each panel its own: a sweep's values need not have the same methods
    figure.suptitle(title, fontsize=11)
    figure.tight_layout()
    _save(figure, path)
    plt.close(figure)


def _log_box_statistics(values: np.ndarray) -> dict[str, Any]:
    """Box-plot statistics (median, quartiles, 1.5-IQR whiskers, outliers) of ``log10(values)``,
    mapped back to the values' scale, for a box plot on a log axis."""
    from matplotlib.cbook import boxplot_stats

    (stats,) = boxplot_stats(np.log10(values))
    return {key: (10.0 ** np.asarray(value) if key != "label" else value) for key, value in stats.items()}


def _draw_boxes(axis, cells, key: str, positions, width: float, color) -> bool:
    """Box plots of the log values of ``key`` in each cell that has them; whether any was drawn."""
    data, at = [], []
    for cell, position in zip(cells, positions):
        values = np.asarray(cell.get(key, []), dtype=float)
        values = values[np.isfinite(values) & (values > 0)]
        if values.size:
            data.append(values)
            at.append(position)
    if not data:
        return False
    boxes = axis.bxp([_log_box_statistics(values) for values in data], positions=at, widths=0.9 * width, patch_artist=True,
                     showfliers=True, flierprops={"markersize": 2, "alpha": 0.5}, medianprops={"color": "black"})
    for patch in boxes["boxes"]:
        patch.set_facecolor(color)
        patch.set_alpha(0.6)
    return True


def _mean_interval(cell, key: str) -> tuple[float, float] | None:
    """The mean of ``key`` over test trajectories and the half-width of its 95 % interval, from the
    cell's values or its summary (a carried cell); None when the cell has neither."""
    values = np.asarray(cell.get(key, []), dtype=float)
    if values.size:
        return float(values.mean()), 1.96 * float(values.std()) / np.sqrt(values.size)
    mean, std, count = cell.get("means", {}).get(key), cell.get("stds", {}).get(key), cell.get("count")
    if mean is None or std is None or not count:
        return None
    return float(mean), 1.96 * float(std) / np.sqrt(count)


def _draw_intervals(axis, cells, key: str, positions, width: float, color) -> bool:
    """The mean of ``key`` with its 95 % interval in each cell (the lower end kept above zero on the
    log axis); whether any was drawn."""
    points = [(position, found) for cell, position in zip(cells, positions) if (found := _mean_interval(cell, key)) is not None]
    points = [(position, (mean, half)) for position, (mean, half) in points if np.isfinite(mean) and mean > 0]
    if not points:
        return False
    at = [position for position, _ in points]
    means = np.asarray([mean for _, (mean, _) in points])
    halves = np.asarray([half for _, (_, half) in points])
    lower = np.minimum(halves, 0.999 * means)
    axis.errorbar(at, means, yerr=[lower, halves], fmt="o", color=color, ecolor=color, capsize=3, ms=5, mec="black", mew=0.5)
    return True


def stiffness_figure(
    per_trajectory: Mapping[str, Mapping[float, Mapping[str, list[float]]]], path: Path, *, title: str, axis_label: str = "m2 (kg)"
) -> None:
    """Per-trajectory errors grouped by the swept parameter's value (m2 in Figure 7; ``axis_label``
    names it), one entry per method: MSE_E (left), MSE_E of each other evaluation (the middle panels,
    when any method has ``mse_e_NAME``, e.g. ``mse_e_tight``) and MSE_q (right), log y-axis.
    ``per_trajectory[method][value] = {"mse_e": [...], "mse_q": [...], "mse_e_tight": [...]}``; a cell
    known only by its summary (a carried result) is ``{"means": {...}, "stds": {...}, "count": n}``.

    Every cell of a panel shows one statistic. Box plots of the log values (quartiles and whiskers of
    the logs: errors spanning decades are skewed, and linear whiskers would always run down to the
    smallest value) when every cell has its per-trajectory values; otherwise the mean over test
    trajectories with its 95 % interval (``± 1.96 std / √n``) for every cell, boxes and summaries
    never mixed."""
    plt = _pyplot()
    methods = list(per_trajectory)
    masses = sorted({m for by_mass in per_trajectory.values() for m in by_mass})
    panels = [("mse_e", "MSE_E per test trajectory (J²)"), *((f"mse_e_{name}", f"MSE_E, {name} solver (J²)") for name in EXTRA_EVALUATIONS),
              ("mse_q", "MSE_q per test trajectory (m²)")]
    panels = [
        (key, unit) for key, unit in panels
        if any(key in values or key in values.get("means", {}) for by_mass in per_trajectory.values() for values in by_mass.values())
    ]
    figure, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.5), squeeze=False)
    axes = axes[0]
    width = 0.8 / max(len(methods), 1)
    for axis, (key, unit) in zip(axes, panels):
        cells = [per_trajectory[name].get(mass, {}) for name in methods for mass in masses]
        summaries = any(key not in cell and key in cell.get("means", {}) for cell in cells)
        for index, name in enumerate(methods):
            color = COLORS.get(name, "tab:purple")
            positions = [group + (index - (len(methods) - 1) / 2) * width for group in range(len(masses))]
            drawn = (_draw_intervals if summaries else _draw_boxes)(axis, [per_trajectory[name].get(m, {}) for m in masses], key,
                                                                      positions, width, color)
            if drawn:
                axis.plot([], [], color=color, lw=6, alpha=0.6, label=LABELS.get(name, name))
        if summaries:
            axis.set_title("mean and 95 % interval over test trajectories (some runs kept only their summary)", fontsize=8)
        axis.set_xticks(range(len(masses)), [f"{m:g}" for m in masses])
        axis.set_xlabel(axis_label)
        axis.set_ylabel(unit)
        axis.set_yscale("log")
        axis.grid(True, axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.suptitle(title, fontsize=11)
    figure.tight_layout()
    # below the panels, where it hides no box (the saved image's tight bounding box takes it in)
    figure.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=len(labels), fontsize=8, frameon=False)
    _save(figure, path)
    plt.close(figure)


def paired_ratio_figure(panels: Mapping[str, Mapping[str, np.ndarray]], path: Path, *, title: str, metric: str) -> None:
    """The ablation's paired comparisons: per panel (a setting), one horizontal box per comparison of
    the per-pair ``log10`` error ratios (first arm over second; left of 0 favours the first), with the
    median marked. One statistic for every box: the distribution of paired ratios. Each comparison keeps
    its own row in every panel (a panel that lacks it leaves the row empty), so one set of labels serves all."""
    plt = _pyplot()
    order, rows = comparison_rows(panels)
    # constrained layout keeps the two-line title clear of the panels' titles (tight_layout did not)
    figure, axes = plt.subplots(1, len(panels), figsize=(max(8.0, 5.0 * len(panels)), 1.5 + 0.55 * len(order)),
                                squeeze=False, sharey=True, layout="constrained")
    for axis, (panel, comparisons) in zip(axes[0], panels.items()):
        data = [np.clip(np.asarray(comparisons[label], dtype=float), -12, 12) for _, label in rows[panel]]
        axis.boxplot(data, positions=[position for position, _ in rows[panel]], orientation="horizontal", widths=0.5,
                     showfliers=True, flierprops={"markersize": 2, "alpha": 0.5})
        axis.axvline(0.0, color="0.3", lw=0.8)
        axis.set_xlabel("log10 ratio, first arm / second", fontsize=8)
        axis.set_title(panel, fontsize=9)
        axis.grid(True, axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(order), 0, -1), order, fontsize=7)  # the axes share y: labelled once
    axes[0][0].set_ylim(0.5, len(order) + 0.5)
    figure.suptitle(f"{title}\npaired {metric} ratios per test trajectory and seed; left of 0 favours the first arm "
                    "(clipped to ±12)", fontsize=9)
    _save(figure, path)
    plt.close(figure)


def comparison_rows(panels: Mapping[str, Mapping[str, Any]]) -> tuple[list[str], dict[str, list[tuple[int, str]]]]:
    """The rows of :func:`paired_ratio_figure`: every panel's comparisons, each once, top to bottom in the order they
    first appear, and for each panel its comparisons as ``(row, label)``, the top row ``len(order)``."""
    order = list(dict.fromkeys(label for comparisons in panels.values() for label in comparisons))
    row = {label: len(order) - index for index, label in enumerate(order)}
    return order, {panel: [(row[label], label) for label in order if label in comparisons] for panel, comparisons in panels.items()}


def _mast_segments(mast, q: np.ndarray) -> list[np.ndarray]:
    """Line segments of one mast configuration: every rod, and the edges of every level."""
    from mdann.systems.mast import rod_nodes

    starts, ends = rod_nodes(mast.units)
    segments = [np.stack([q[s], q[e]]) for s, e in zip(starts, ends)]
    for level in range(mast.units + 1):
        corners = q[4 * level : 4 * level + 4]
        segments += [np.stack([corners[i], corners[(i + 1) % 4]]) for i in range(4)]
    return segments


def _draw_mast(axis, mast, q: np.ndarray, title: str, limits: tuple[float, float]) -> None:
    from mdann.systems.mast import rod_nodes

    rods = len(rod_nodes(mast.units)[0])
    for index, segment in enumerate(_mast_segments(mast, q)):
        is_rod = index < rods
        axis.plot(*segment.T, color="tab:blue" if is_rod else "0.6", lw=1.2 if is_rod else 0.7)
    axis.scatter(*q.T, s=6, color="black")
    half, top = limits
    axis.set_xlim(-half, half)
    axis.set_ylim(-half, half)
    axis.set_zlim(0, top)
    axis.set_xticks([-round(half, 1), 0.0, round(half, 1)])
    axis.set_yticks([-round(half, 1), 0.0, round(half, 1)])
    axis.set_box_aspect((2 * half, 2 * half, top))
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.set_zlabel("z (m)")
    axis.set_title(title, fontsize=9)


def mast_deployment_figure(deployment, path: Path) -> None:
    """Paper Fig. 9: u(t) (for a learned control also its difference to the closed form, right axis);
    the height of corner 1 of every level; the top's speed error ``max |ż − 0.3|`` and the maximum
    position, velocity and acceleration constraint violations over all rows, log axes (a speed that
    is flat on a linear axis says nothing about how well it is tracked)."""
    plt = _pyplot()
    t = deployment.t
    floor = 1e-18
    figure, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    axes[0, 0].plot(t, deployment.u, color="tab:red", label=f"{deployment.control} u(t)")
    if not deployment.mast.consistent_mass:
        import jax

        closed_form = np.asarray(jax.vmap(deployment.mast.closed_form_control)(t))
        axes[0, 0].plot(t, closed_form, "k--", lw=0.8, label="closed form")
        if deployment.control != "exact":
            difference = axes[0, 0].twinx()
            difference.plot(t, deployment.u - closed_form, color="tab:gray", lw=0.8)
            difference.set_ylabel(f"{deployment.control} u − closed form (N), grey", color="tab:gray")
    axes[0, 0].set_ylabel("pull on each base corner u (N)")
    axes[0, 0].legend(fontsize=8, loc="upper center")
    colors = plt.cm.viridis(np.linspace(0, 1, deployment.mast.units + 1))
    for level in range(deployment.mast.units + 1):
        axes[0, 1].plot(t, deployment.levels_height[:, level], color=colors[level], label=f"level {level}")
    axes[0, 1].set_ylabel("height of corner 1 (m)")
    axes[0, 1].legend(fontsize=7, ncol=2)
    positive = deployment.speed_error[deployment.speed_error > 0]  # t = 0 is exact: keep it off the bottom of the axis
    axes[0, 2].plot(t, np.maximum(deployment.speed_error, positive.min() / 10 if positive.size else floor), color="tab:red")
    axes[0, 2].set_yscale("log")
    axes[0, 2].set_ylabel(f"top speed error max |ż − {float(deployment.mast.speed):g}| (m/s)")
    axes[0, 2].grid(True, which="major", alpha=0.3)
    for axis, values, label in (
        (axes[1, 0], deployment.position_violation, r"max $|\Phi|$ over all rows"),
        (axes[1, 1], deployment.velocity_violation, r"max $|\dot\Phi|$ over all rows"),
        (axes[1, 2], deployment.acceleration_violation, r"max $|\ddot\Phi|$ over all rows"),
    ):
        axis.plot(t, np.maximum(values, floor), color="tab:purple")
        axis.set_yscale("log")
        axis.set_ylabel(label)
        axis.grid(True, which="major", alpha=0.3)
    for axis in axes.flat:
        axis.set_xlabel("t (s)")
    figure.suptitle(
        f"Scissor mast, {deployment.mast.units} units: {deployment.control} control, deployment in {deployment.deployment_time:.4f} s",
        fontsize=11,
    )
    figure.tight_layout()
    _save(figure, path)
    plt.close(figure)


def mast_shape_figure(deployment, path: Path) -> None:
    """Paper Fig. 10: the folded and the fully extended mast in 3D."""
    plt = _pyplot()
    figure = plt.figure(figsize=(10, 6))
    limits = (0.6 * float(deployment.mast.rod_length), 1.05 * float(deployment.q[:, :, 2].max()))
    for index, (sample, label) in enumerate(((0, "folded, t = 0"), (-1, f"extended, t = {deployment.t[-1]:.2f} s"))):
        axis = figure.add_subplot(1, 2, index + 1, projection="3d")
        _draw_mast(axis, deployment.mast, deployment.q[sample], label, limits)
    figure.tight_layout()
    _save(figure, path)
    plt.close(figure)


def mast_animation(deployment, path: Path, *, frames: int = 40) -> None:
    """A GIF of the deployment (``frames`` evenly spaced samples)."""
    import tempfile

    from matplotlib.animation import FuncAnimation, PillowWriter

    from mdann import _io

    plt = _pyplot()
    figure = plt.figure(figsize=(4.5, 6))
    axis = figure.add_subplot(projection="3d")
    limits = (0.6 * float(deployment.mast.rod_length), 1.05 * float(deployment.q[:, :, 2].max()))
    samples = np.unique(np.linspace(0, len(deployment.t) - 1, frames).round().astype(int))

    def draw(frame: int):
        axis.cla()
        index = samples[frame]
        _draw_mast(axis, deployment.mast, deployment.q[index], f"t = {deployment.t[index]:.1f} s", limits)

    animation = FuncAnimation(figure, draw, frames=len(samples))
    with tempfile.TemporaryDirectory() as directory:
        temporary = Path(directory) / "deployment.gif"
        animation.save(temporary, writer=PillowWriter(fps=10))
        _io.atomic_write_bytes(path, temporary.read_bytes())
    plt.close(figure)
