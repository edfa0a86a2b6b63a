"""A plan drawn to a PNG: the array, the obstacles (as given and inflated), the targets, the planned
and the simulated paths (``daqctl plan --plot``): the user checks a plan by eye before playing it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from daqctl.models import MultiTrajectoryResult, TrajectoryResult
from daqctl.planner.models import Plan
from daqctl.planner.multi_models import MultiPlan
from daqctl.rig import Rig


def _array_figure(rig: Rig, *, labels: bool) -> tuple[Any, Any, Any, Any]:
    """A figure of the array in its frame (µm): each MPM's top, with its id if ``labels``; matplotlib loaded here.

    Returns the figure, its axes, and the ``patches`` and ``pyplot`` modules the callers draw with.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    mpm = rig.physics.mpm.dimensions_mm[:2] if rig.physics is not None else (2.0, 2.0)
    for a in rig.array.actuators:
        x, y = a.position_mm[0] * 1000, a.position_mm[1] * 1000
        w, h = mpm[0] * 1000, mpm[1] * 1000
        ax.add_patch(mpatches.Rectangle((x - w / 2, y - h / 2), w, h, fc="0.85", ec="0.5", lw=0.8))
        if labels:
            ax.annotate(a.id, (x, y), ha="center", va="center", fontsize=8, color="0.4")
    return fig, ax, mpatches, plt


def plot_plan(plan: Plan, rig: Rig, path: str | Path, *, result: TrajectoryResult | None = None) -> None:
    """Draw ``plan`` (and, after a run, what the plate did) in the array's frame, µm."""
    fig, ax, mpatches, plt = _array_figure(rig, labels=True)
    bx0, by0, bx1, by1 = plan.boundary_um
    ax.add_patch(
        mpatches.Rectangle((bx0, by0), bx1 - bx0, by1 - by0, fill=False, ec="tab:green", ls="--", lw=1, label="reach")
    )
    for k, infl in enumerate(plan.inflated_obstacles):
        poly = mpatches.Polygon(infl.polygon_um, closed=True, fc="tab:red", alpha=0.12, ec="tab:red", lw=0.8)
        poly.set_label("inflated obstacle" if k == 0 else None)
        ax.add_patch(poly)
    for k, ob in enumerate(plan.obstacles):
        label = "obstacle" if k == 0 else None
        if ob.rect_um is not None:
            x0, y0, x1, y1 = ob.rect_um
            ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc="tab:red", alpha=0.5, label=label))
        elif ob.circle_um is not None:
            cx, cy, r = ob.circle_um
            ax.add_patch(mpatches.Circle((cx, cy), r, fc="tab:red", alpha=0.5, label=label))
    px = [p[0] for p in plan.predicted_um]
    py = [p[1] for p in plan.predicted_um]
    ax.plot(px, py, "-o", color="tab:blue", ms=2.5, lw=1.2, label="planned")
    if result is not None:
        pts = [p for p in result.measured_um if p is not None]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "-s", color="tab:orange", ms=2, lw=1, label="simulated")
        if result.camera_um:
            ax.plot(
                [c.position_um[0] for c in result.camera_um],
                [c.position_um[1] for c in result.camera_um],
                "x",
                color="k",
                ms=5,
                label="camera (re-plan)",
            )
    ax.plot([plan.start_um[0]], [plan.start_um[1]], "o", color="k", ms=6, label="start")
    for k, t in enumerate(plan.targets_um):
        ax.plot([t[0]], [t[1]], "*", color="tab:purple", ms=11, label="targets" if k == 0 else None)
        ax.annotate(str(k), (t[0], t[1]), textcoords="offset points", xytext=(5, 5), fontsize=8)
    # the view: the paths, targets and obstacles near them (the whole array would hide a 300 µm path)
    xs = [*px, *(t[0] for t in plan.targets_um)]
    ys = [*py, *(t[1] for t in plan.targets_um)]
    if result is not None:
        xs += [p[0] for p in result.measured_um if p is not None]
        ys += [p[1] for p in result.measured_um if p is not None]
    for infl in plan.inflated_obstacles:
        xs += [min(max(infl.outer_um[0], bx0), bx1), min(max(infl.outer_um[2], bx0), bx1)]
        ys += [min(max(infl.outer_um[1], by0), by1), min(max(infl.outer_um[3], by0), by1)]
    pad = 0.15 * max(max(xs) - min(xs), max(ys) - min(ys), 200.0)
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (µm, array frame)")
    ax.set_ylabel("y (µm)")
    title = f"{plan.rig}: {plan.step_count} steps, grid {plan.grid_um[0] or 0:.1f} × {plan.grid_um[1] or 0:.1f} µm"
    if result is not None and result.final_error_um is not None:
        ex, ey = result.final_error_um
        title += f", final error ({ex:.1f}, {ey:.1f}) µm"
    ax.set_title(title, fontsize=10)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    plt.close(fig)


def plot_multi(plan: MultiPlan, rig: Rig, path: str | Path, *, result: MultiTrajectoryResult | None = None) -> None:
    """Draw a plan of several objects: the array, the obstacles, each object's start, targets, planned path
    (and, after a run, its simulated path), one colour per object."""
    fig, ax, mpatches, plt = _array_figure(rig, labels=False)
    for ob in plan.obstacles:
        if ob.rect_um is not None:
            x0, y0, x1, y1 = ob.rect_um
            ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc="tab:red", alpha=0.5))
        elif ob.circle_um is not None:
            cx, cy, r = ob.circle_um
            ax.add_patch(mpatches.Circle((cx, cy), r, fc="tab:red", alpha=0.5))
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    measured = {o.name: o for o in result.objects} if result is not None else {}
    for k, op in enumerate(plan.objects):
        c = colours[k % len(colours)]
        w, h = op.object_um
        sx, sy = op.start_um
        ax.add_patch(mpatches.Rectangle((sx - w / 2, sy - h / 2), w, h, fill=False, ec=c, ls=":", lw=1))
        ax.plot(
            [p[0] for p in op.predicted_um],
            [p[1] for p in op.predicted_um],
            "-",
            color=c,
            lw=1.2,
            label=f"{op.name} planned",
        )
        for t in op.targets_um:
            ax.plot([t[0]], [t[1]], "*", color=c, ms=10)
        run = measured.get(op.name)
        if run is not None:
            pts = [p for p in run.measured_um if p is not None]
            ax.plot(
                [p[0] for p in pts], [p[1] for p in pts], "--s", color=c, ms=2, lw=0.8, label=f"{op.name} simulated"
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.set_title(f"{rig.name}: {len(plan.objects)} objects, {plan.window_count} windows ({plan.algorithm})")
    ax.legend(loc="upper right", fontsize=7)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
