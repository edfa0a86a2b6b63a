"""``daqctl step-table`` and ``daqctl plan``: make a step table; plan (and play) a trajectory.

The planner's commands in one place; :mod:`daqctl.cli.main` registers them with the others.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from daqctl.cli._common import ColdClock, add_command, backend_args, backend_kwargs, complete, read_document, rig_arg
from daqctl.errors import PlanningError
from daqctl.models import SequenceSummary
from daqctl.planner.geometry import plate_start_um
from daqctl.planner.models import Plan
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.plan import Planner
from daqctl.planner.table import resolve_step_table
from daqctl.planner.trajectory import MultiTrajectory, Trajectory, parse_trajectory_document_json
from daqctl.rig import Rig, load_rig

#: [DAA2x2] §5.4: RMSE of the rectangle's step types, 8 open-loop runs, 1 A holding.
PAPER_RECTANGLE_RMSE_UM = 19.8


def cmd_step_table(args: argparse.Namespace) -> int:
    """Measure a step table on the rig (the simulator: every step's displacement is known) and write the CSV."""
    from daqctl.backends import build_controller
    from daqctl.execution.step_tables import ScanPlan, measure_step_table
    from daqctl.terminal import cli_display

    rig = load_rig(args.rig)
    if args.every_a <= 0 or args.to_a < args.from_a:
        raise PlanningError("--from-a, --to-a, --every-a: need from ≤ to and every > 0", code="step_table.args")
    n = math.floor((args.to_a - args.from_a) / args.every_a + 1e-9) + 1
    scan = ScanPlan(
        holdings_a=tuple(args.holding),
        currents_a=tuple(round(args.from_a + k * args.every_a, 4) for k in range(n)),
        refine_levels=args.refine,
        repeat=args.repeat,
    )
    controller = build_controller(rig, args.backend, **backend_kwargs(args))
    meta = {
        "source": f"daqctl step-table on rig {rig.name!r} ({args.backend} backend)",
        "rig": str(args.rig),
        "backend": args.backend,
        "command": " ".join(["daqctl", *sys.argv[1:]]) if sys.argv[0].endswith("daqctl") else "daqctl step-table",
    }
    if args.backend == "sim" and rig.physics is not None:
        meta["seed"] = str(rig.physics.seed)
    display = cli_display(json=False, forced=args.progress)
    with controller, display:
        hook = display.counter("step table", "points") if display.enabled else None
        table = measure_step_table(controller, scan, meta=meta, progress=hook)
    Path(args.output).write_text(table.to_csv(), encoding="utf-8")
    print(f"wrote {args.output}: {len(table.rows)} rows")
    return 0


def _load(args: argparse.Namespace) -> tuple[Rig, Trajectory | MultiTrajectory, Planner]:
    rig = load_rig(args.rig)
    path = Path(args.trajectory)
    traj = parse_trajectory_document_json(read_document(path, "trajectory"), str(path))
    return rig, traj, Planner(resolve_step_table(rig, args.rig, args.step_table), rig)


def _print_plan(plan: Plan, out: Any) -> None:
    grid = sum(1 for s in plan.steps if s.kind == "grid")
    gx, gy = (f"{g:.1f}" if g is not None else "-" for g in plan.grid_um)
    print(
        f"plan            {plan.step_count} steps ({grid} grid, {plan.step_count - grid} corrections), "
        f"grid {gx} × {gy} µm, {plan.duration_s:.2f} s, energy {plan.energy.total_a2s:.2f} A²s",
        file=out,
    )
    x0, y0, x1, y1 = plan.boundary_um
    print(
        f"reach           [{x0:.0f}, {y0:.0f}, {x1:.0f}, {y1:.0f}] µm for a "
        f"{plan.object_um[0]:g} × {plan.object_um[1]:g} µm object; {len(plan.obstacles)} obstacle(s), "
        f"margin {plan.safety_margin_um:g} µm",
        file=out,
    )
    print("   #  step  driving A  expected dx, dy (µm)   target  kind", file=out)
    for k, s in enumerate(plan.steps):
        ex, ey = s.expected_um
        print(
            f"  {k:>2}  {s.axis}{s.direction}   {s.driving_a:8.4f}  {ex:9.1f} {ey:9.1f}        {s.target:>4}  {s.kind}"
            + (f" (after repositioning {s.repositioned})" if s.repositioned else ""),
            file=out,
        )
    end = plan.predicted_um[-1]
    ex, ey = plan.predicted_final_error_um
    print(f"predicted end   ({end[0]:.1f}, {end[1]:.1f}) µm, error ({ex:.1f}, {ey:.1f}) µm", file=out)


def _print_run(summary: SequenceSummary, out: Any) -> None:
    t = summary.trajectory
    if t is None:
        return
    print(f"played          {t.steps} steps, outcome {summary.outcome}, {t.replans} re-plan(s)", file=out)
    if t.final_position_um is not None and t.final_error_um is not None:
        x, y = t.final_position_um
        ex, ey = t.final_error_um
        print(f"final position  ({x:.1f}, {y:.1f}) µm, error ({ex:.1f}, {ey:.1f}) µm", file=out)
    if t.step_end_rmse_um is not None:
        rx, ry = t.step_end_rmse_um
        print(
            f"step-end RMSE   x {rx:.1f} µm, y {ry:.1f} µm against the plan "
            f"([DAA2x2]'s rectangle: {PAPER_RECTANGLE_RMSE_UM} µm, open loop)",
            file=out,
        )


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan a trajectory (print, --json, --plot); with --run, play it and report where the object went."""
    from daqctl.control import RigController

    rig, traj, planner = _load(args)
    if isinstance(traj, MultiTrajectory):
        return _plan_multi(args, rig, traj, planner)
    summary: SequenceSummary | None = None
    if not args.run:
        if traj.start_um is None:
            raise PlanningError(
                "start_um: required without --run (with --run --backend sim the simulated plate's start is used)",
                code="trajectory.start",
            )
        plan = planner.plan(traj)
        if plan.sequence is not None:
            from daqctl.sequences import parse_sequence

            # the interlocks' verdict on the plan, from a cold start; nothing is played
            cold = RigController(rig, ColdClock())  # type: ignore[arg-type]  # only clock_s() is used
            cold.validate(parse_sequence(plan.sequence, "the planned sequence"))
    else:
        summary, plan = _run(args, rig, traj, planner)
    if args.plot:
        from daqctl.cli.plot_trajectory import plot_plan

        plot_plan(plan, rig, args.plot, result=summary.trajectory if summary is not None else None)
    if args.json:
        _print_json(plan, summary)
    else:
        _print_plan(plan, sys.stdout)
        if summary is not None:
            _print_run(summary, sys.stdout)
        if args.plot:
            print(f"wrote {args.plot}")
    if summary is not None and summary.outcome != "completed":
        return 1
    return 0


def _run(args: argparse.Namespace, rig: Rig, traj: Trajectory, planner: Planner) -> tuple[SequenceSummary, Plan]:
    from daqctl.backends import build_controller
    from daqctl.execution.executor import TrajectoryExecutor, sim_camera, sim_rig_starting_at
    from daqctl.terminal import TrajectoryWatch, cli_display

    if args.backend == "sim":
        start = traj.start_um
        run_rig = sim_rig_starting_at(rig, (float(start[0]), float(start[1])) if start is not None else None)
        if start is None:
            traj = traj.model_copy(update={"start_um": plate_start_um(run_rig)})
    else:
        run_rig = rig
        if traj.replan_every_steps is not None:
            raise PlanningError(
                "replan_every_steps: on a real rig the positions come from a camera process through the service "
                "(daqctl serve, POST /api/v1/positions); the CLI plays open loop only",
                code="trajectory.no_position",
            )
    controller = build_controller(run_rig, args.backend, **backend_kwargs(args))
    planner = Planner(planner.table, run_rig, config=planner.config)
    display = cli_display(json=args.json, forced=args.progress)
    with controller, display:
        executor = TrajectoryExecutor(controller, planner, source=sim_camera(controller))
        plan = executor.plan(traj)
        with TrajectoryWatch(display, controller, plan.step_count) as watch:
            summary = executor.run(traj, on_step=lambda e: watch.on_step(e.step, e.steps_total))
    return summary, plan


def _plan_multi(args: argparse.Namespace, rig: Rig, traj: MultiTrajectory, single: Planner) -> int:
    """``daqctl plan`` of a document of several objects: print or --json the plan; --run plays it."""
    from daqctl.control import RigController
    from daqctl.execution.multi import MultiExecutor, sim_rig_with_starts
    from daqctl.planner.multi import MultiPlanner
    from daqctl.sequences import parse_sequence

    summary: SequenceSummary | None = None
    if not args.run:
        plan = MultiPlanner(single.table, rig, config=single.config).plan(traj)
        if plan.sequence is not None:  # the interlocks' verdict from a cold start; nothing is played
            cold = RigController(rig, ColdClock())  # type: ignore[arg-type]  # only clock_s() is used
            cold.validate(parse_sequence(plan.sequence, "the planned sequence"))
    else:
        from daqctl.backends import build_controller

        run_rig = rig
        if args.backend == "sim":
            run_rig = sim_rig_with_starts(rig, {o.name: o.start_um for o in traj.objects if o.start_um is not None})
        elif traj.replan_every_steps is not None:
            raise PlanningError(
                "replan_every_steps: several objects are measured closed loop on the simulator only (a camera per "
                "object); on a real rig the CLI plays open loop",
                code="trajectory.no_position",
            )
        planner = MultiPlanner(single.table, run_rig, config=single.config)
        with build_controller(run_rig, args.backend, **backend_kwargs(args)) as controller:
            executor = MultiExecutor(controller, planner)
            plan = executor.plan(traj)
            summary, _result = executor.run(traj)
    if args.plot:
        from daqctl.cli.plot_trajectory import plot_multi

        plot_multi(plan, rig, args.plot, result=summary.multi_trajectory if summary is not None else None)
    if args.json:
        _print_json(plan, summary)
    else:
        _print_multi(plan, sys.stdout)
        if summary is not None and summary.multi_trajectory is not None:
            r = summary.multi_trajectory
            print(f"played          {r.windows} windows, outcome {summary.outcome}, {r.replans} re-plan(s)")
            for o in r.objects:
                if o.final_position_um is not None and o.final_error_um is not None:
                    (x, y), (ex, ey) = o.final_position_um, o.final_error_um
                    print(f"  {o.name:<12}  final ({x:.1f}, {y:.1f}) µm, error ({ex:.1f}, {ey:.1f}) µm")
        if args.plot:
            print(f"wrote {args.plot}")
    return 0 if summary is None or summary.outcome == "completed" else 1


def _print_multi(plan: MultiPlan, out: Any) -> None:
    gx, gy = plan.grid_um
    print(
        f"plan            {len(plan.objects)} objects, {plan.window_count} windows ({plan.duration_s:.2f} s; one at a "
        f"time {plan.one_at_a_time_windows} windows, {plan.one_at_a_time_s:.2f} s), grid {gx:.1f} × {gy:.1f} µm, "
        f"margin {plan.safety_margin_um:g} µm",
        file=out,
    )
    gap = "-" if plan.smallest_gap_um is None else f"{plan.smallest_gap_um:.0f} µm"
    print(
        f"planner         {plan.algorithm} (order {', '.join(plan.order)}), smallest swept gap {gap}, "
        f"{plan.search['time_ms']:.0f} ms",
        file=out,
    )
    for op in plan.objects:
        end = op.predicted_um[-1]
        ex, ey = op.predicted_final_error_um
        windows = [s.window for s in op.steps]
        span = f"windows {windows[0]}–{windows[-1]}" if windows else "no step"
        print(
            f"  {op.name:<12}  {op.step_count} steps ({span}), ({op.start_um[0]:.0f}, {op.start_um[1]:.0f}) → "
            f"({end[0]:.1f}, {end[1]:.1f}) µm, predicted error ({ex:.1f}, {ey:.1f}) µm",
            file=out,
        )


def add_parsers(sub: Any) -> None:
    """Register ``step-table`` and ``plan`` on the CLI's subparsers."""
    st = add_command(sub, "step-table", "measure a step table (driving current → step) on the simulator")
    rig_arg(st)
    backend_args(st)
    complete(st.add_argument("-o", "--output", required=True, help="CSV file to write"))
    st.add_argument("--holding", type=float, nargs="+", default=[0.0, 1.0], help="holding currents, A (0 1)")
    st.add_argument("--from-a", type=float, default=1.0, dest="from_a", help="lowest driving current (1 A)")
    st.add_argument("--to-a", type=float, default=10.0, dest="to_a", help="highest driving current (10 A)")
    st.add_argument("--every-a", type=float, default=0.25, dest="every_a", help="first-pass spacing (0.25 A)")
    st.add_argument("--refine", type=int, default=3, help="passes half-way where the step changes fast (3)")
    st.add_argument("--repeat", type=int, default=4, help="steps per direction and point (4)")
    st.add_argument("--progress", action="store_true", help="show progress even when stderr is not a terminal")
    st.set_defaults(func=cmd_step_table)

    pl = add_command(sub, "plan", "plan a trajectory (A* over the step grid); --run plays it")
    complete(pl.add_argument("trajectory", help="trajectory JSON file"))
    rig_arg(pl)
    complete(
        pl.add_argument(
            "--step-table", dest="step_table", help="step table CSV (default: the rig's [planner] step_table)"
        )
    )
    pl.add_argument("--run", action="store_true", help="play the plan (on --backend)")
    backend_args(pl)
    pl.add_argument("--json", action="store_true", help="print the plan (and the run) as JSON (no progress)")
    complete(pl.add_argument("--plot", metavar="PNG", help="draw the array, obstacles, targets and paths"))
    pl.add_argument("--progress", action="store_true", help="--run: show progress even when stderr is not a terminal")
    pl.set_defaults(func=cmd_plan)


def _print_json(plan: Plan | MultiPlan, summary: SequenceSummary | None) -> None:
    """``--json``: the plan, and after ``--run`` the run's summary, as one document."""
    doc: dict[str, Any] = {"plan": plan.model_dump(mode="json")}
    if summary is not None:
        doc["run"] = summary.model_dump(mode="json", exclude_none=True)
    print(json.dumps(doc, indent=2))
