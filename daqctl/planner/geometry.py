"""Where the object's centre may be: the reachable area and the obstacles inflated by its footprint.

Why rounded rectangles: the object is a ``w × h`` rectangle that keeps ``margin`` from every
obstacle, so the forbidden set for its centre is the Minkowski sum obstacle ⊕ footprint ⊕
disc(margin). A rectangle gives a rectangle grown by ``w/2, h/2`` with corners rounded by
``margin``; a circle of radius r gives the footprint grown by ``r + margin``, again a
rounded rectangle. One convex shape for both, exact, with closed forms for what the planner
asks: does an axis-aligned move touch it (row/column intervals, vectorised over the grid),
and does any segment enter it (segment-to-box distance against the corner radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from daqctl.planner.trajectory import Obstacle
from daqctl.rig import Rig

F64 = npt.NDArray[np.float64]
Pt = tuple[float, float]
Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class Workspace:
    """The reachable area of one object on one array: the box its centre may be in, µm.

    Args:
        boundary_um: ``(x0, y0, x1, y1)`` in the array's frame.
        object_um: The object's footprint ``(w, h)``.
    """

    boundary_um: tuple[float, float, float, float]
    object_um: tuple[float, float]

    def contains(self, p: tuple[float, float], tol_um: float = 1e-6) -> bool:
        """Whether the centre ``p`` is inside the reachable area (edges included)."""
        x0, y0, x1, y1 = self.boundary_um
        return x0 - tol_um <= p[0] <= x1 + tol_um and y0 - tol_um <= p[1] <= y1 + tol_um


def plate_start_um(rig: Rig) -> tuple[float, float]:
    """Where the simulated plate's centre starts in the array's frame, µm (physics.plate.start_center_mm,
    else the mean of the actuators: the plant's own rule)."""
    if rig.physics is not None and rig.physics.plate.start_center_mm is not None:
        x, y = rig.physics.plate.start_center_mm
        return x * 1000.0, y * 1000.0
    pos = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64)
    c = pos.mean(axis=0) * 1000.0
    return float(c[0]), float(c[1])


def rig_object_um(rig: Rig) -> tuple[float, float] | None:
    """The rig's conveyed object's footprint, µm: ``[planner] object_mm``, else ``physics.plate.size_mm``."""
    if rig.planner is not None and rig.planner.object_mm is not None:
        w, h = rig.planner.object_mm
        return w * 1000.0, h * 1000.0
    if rig.physics is not None:
        w, h = rig.physics.plate.size_mm
        return w * 1000.0, h * 1000.0
    return None


def workspace_for(rig: Rig, object_um: tuple[float, float]) -> Workspace:
    """The reachable area of an object of footprint ``object_um`` on ``rig``.

    ``[planner] boundary_mm`` when the rig gives it. Otherwise, per axis: an object larger
    than the array must cover every MPM (only the MPMs under it move it, and an MPM at its
    edge would catch it), so its centre stays between ``max + m − w/2`` and ``min − m + w/2``
    (m: half the MPM, ``min``/``max``: the outermost cavity centres); a smaller one must stay
    on the MPMs, so the same two numbers the other way round.
    """
    if rig.planner is not None and rig.planner.boundary_mm is not None:
        b = rig.planner.boundary_mm
        return Workspace((b[0] * 1000.0, b[1] * 1000.0, b[2] * 1000.0, b[3] * 1000.0), object_um)
    pos = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64) * 1000.0
    half_mpm = (
        np.array(rig.physics.mpm.dimensions_mm[:2], dtype=np.float64) * 500.0
        if rig.physics is not None
        else np.zeros(2)
    )
    lo = pos.min(axis=0) - half_mpm
    hi = pos.max(axis=0) + half_mpm
    half_obj = np.array(object_um, dtype=np.float64) / 2.0
    a = hi - half_obj
    b = lo + half_obj
    x0, x1 = sorted((float(a[0]), float(b[0])))
    y0, y1 = sorted((float(a[1]), float(b[1])))
    return Workspace((x0, y0, x1, y1), object_um)


@dataclass(frozen=True)
class Inflated:
    """An obstacle grown by the object's footprint and the safety margin: a rounded rectangle.

    The shape is every point within ``radius_um`` of the inner box ``(x0, y0, x1, y1)``.
    """

    index: int
    obstacle: Obstacle
    box_um: tuple[float, float, float, float]
    radius_um: float

    @property
    def outer_um(self) -> tuple[float, float, float, float]:
        """Bounding box of the shape."""
        x0, y0, x1, y1 = self.box_um
        r = self.radius_um
        return x0 - r, y0 - r, x1 + r, y1 + r

    def describe(self) -> str:
        """The source obstacle, for messages."""
        return self.obstacle.describe(self.index)

    def distance_um(self, p: tuple[float, float]) -> float:
        """Distance from ``p`` to the inner box (the shape is where it is ≤ radius)."""
        x0, y0, x1, y1 = self.box_um
        dx = max(x0 - p[0], 0.0, p[0] - x1)
        dy = max(y0 - p[1], 0.0, p[1] - y1)
        return math.hypot(dx, dy)

    def contains(self, p: tuple[float, float]) -> bool:
        """Whether the centre ``p`` is inside (or on the edge of) the shape."""
        return self.distance_um(p) <= self.radius_um

    def segment_enters(self, p: tuple[float, float], q: tuple[float, float]) -> bool:
        """Whether the centre, moving from ``p`` to ``q``, touches the shape (closed, as the grid's blocking)."""
        return _segment_box_distance(p, q, self.box_um) <= self.radius_um

    def row_interval(self, y: F64) -> tuple[F64, F64]:
        """For horizontal lines at heights ``y``: the x-interval of the shape on each (NaN where none)."""
        x0, y0, x1, y1 = self.box_um
        d = np.maximum(np.maximum(y0 - y, 0.0), y - y1)
        half = np.sqrt(np.where(d <= self.radius_um, self.radius_um**2 - d**2, np.nan))
        return x0 - half, x1 + half

    def column_interval(self, x: F64) -> tuple[F64, F64]:
        """For vertical lines at ``x``: the y-interval of the shape on each (NaN where none)."""
        x0, y0, x1, y1 = self.box_um
        d = np.maximum(np.maximum(x0 - x, 0.0), x - x1)
        half = np.sqrt(np.where(d <= self.radius_um, self.radius_um**2 - d**2, np.nan))
        return y0 - half, y1 + half

    def polygon_um(self, per_corner: int = 8) -> list[list[float]]:
        """The outline as a closed polygon (corner arcs sampled), counter-clockwise, for drawing."""
        x0, y0, x1, y1 = self.box_um
        r = self.radius_um
        pts: list[list[float]] = []
        for cx, cy, a0 in ((x1, y0, -90.0), (x1, y1, 0.0), (x0, y1, 90.0), (x0, y0, 180.0)):
            for k in range(per_corner + 1):
                a = math.radians(a0 + 90.0 * k / per_corner)
                pts.append([round(cx + r * math.cos(a), 3), round(cy + r * math.sin(a), 3)])
        return pts


def inflate(obstacles: list[Obstacle], object_um: tuple[float, float], margin_um: float) -> list[Inflated]:
    """Each obstacle ⊕ the object's footprint ⊕ a disc of the safety margin."""
    hw, hh = object_um[0] / 2.0, object_um[1] / 2.0
    out = []
    for i, ob in enumerate(obstacles):
        if ob.rect_um is not None:
            x0, y0, x1, y1 = ob.rect_um
            out.append(Inflated(i, ob, (x0 - hw, y0 - hh, x1 + hw, y1 + hh), margin_um))
        else:
            assert ob.circle_um is not None
            cx, cy, r = ob.circle_um
            out.append(Inflated(i, ob, (cx - hw, cy - hh, cx + hw, cy + hh), r + margin_um))
    return out


def _point_box_distance(p: Pt, box: Box) -> float:
    x0, y0, x1, y1 = box
    return math.hypot(max(x0 - p[0], 0.0, p[0] - x1), max(y0 - p[1], 0.0, p[1] - y1))


def _point_segment_distance(c: Pt, p: Pt, q: Pt) -> float:
    vx, vy = q[0] - p[0], q[1] - p[1]
    length2 = vx * vx + vy * vy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((c[0] - p[0]) * vx + (c[1] - p[1]) * vy) / length2))
    return math.hypot(p[0] + t * vx - c[0], p[1] + t * vy - c[1])


def _segment_crosses_box(
    p: tuple[float, float], q: tuple[float, float], box: tuple[float, float, float, float]
) -> bool:
    """Liang–Barsky clip: does the segment meet the (closed) box?"""
    x0, y0, x1, y1 = box
    t0, t1 = 0.0, 1.0
    dx, dy = q[0] - p[0], q[1] - p[1]
    for pk, qk in ((-dx, p[0] - x0), (dx, x1 - p[0]), (-dy, p[1] - y0), (dy, y1 - p[1])):
        if pk == 0:
            if qk < 0:
                return False
            continue
        t = qk / pk
        if pk < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def _segment_box_distance(
    p: tuple[float, float], q: tuple[float, float], box: tuple[float, float, float, float]
) -> float:
    """Exact distance between a segment and a box: 0 if they meet, else the least over the
    segment's ends to the box and the box's corners to the segment (for two disjoint convex
    shapes the minimum is reached at a vertex of one of them)."""
    if _segment_crosses_box(p, q, box):
        return 0.0
    x0, y0, x1, y1 = box
    d = min(_point_box_distance(p, box), _point_box_distance(q, box))
    for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        d = min(d, _point_segment_distance(c, p, q))
    return d
