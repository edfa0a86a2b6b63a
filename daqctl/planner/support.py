"""Which EDAs lie under an object, and whether they are enough to carry and move it.

Why three: the plate is a rigid plane resting on elastic MPM tops ([Conveyor8] Eqs. 9–13,
``docs/physics.md``): its height and two tilts are fixed by the supports, which is
determinate for three or more non-collinear supports with the mass centre inside them. On
two (or on a line of them) the plate tips about that line onto the structure, which then
takes part of its weight and holds it by friction: the step is no longer the table's. So an
object may only be where at least :data:`MIN_SUPPORTS` MPMs carry it, not all on one line,
and its centre lies inside their convex hull by at least :data:`HULL_MARGIN_UM` (the mass
centre of a uniform plate is its centre).

An MPM *carries* the object when the footprint covers its top's centre wherever the MPM rests
in its cavity (the cavity centre inside the footprint shrunk by half the stroke): the top is
then at least half under the plate, and the simulator gives an MPM's top to the plate
covering most of it (``docs/physics.md``, "Which MPMs carry a plate"). The EDAs *driven* for
the object are every MPM whose top (grown by half the stroke) the footprint touches at all:
one only partly under may still carry part of the plate, and one driven without a plate on
it moves alone in its cavity, harmlessly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from daqctl.rig import Rig

F64 = npt.NDArray[np.float64]
Box = tuple[float, float, float, float]

#: The fewest MPM tops that carry a plate determinately (three non-collinear points fix a plane).
MIN_SUPPORTS = 3
#: How far inside the supports' convex hull the centre must be, µm: on the hull's edge the plate is on
#: the point of tipping (the load on the far supports is zero).
HULL_MARGIN_UM = 500.0


@dataclass(frozen=True)
class ArrayTops:
    """The MPM tops of an array, in the array's frame (µm), grown by half the stroke.

    Attributes:
        ids: Actuator ids in rig order.
        centres_um: ``(n, 2)`` cavity centres.
        half_um: Half the grown top per axis (MPM half-size + half the stroke).
        half_stroke_um: Half the stroke: how far the top's centre is from the cavity's.
    """

    ids: tuple[str, ...]
    centres_um: F64
    half_um: tuple[float, float]
    half_stroke_um: float
    #: The convex hull of each set of carriers met so far (keyed by the set), counter-clockwise.
    _hulls: dict[bytes, list[tuple[float, float]]] = field(default_factory=dict, compare=False, repr=False)

    def hull_depths_um(self, carriers: npt.NDArray[np.bool_], ps: F64) -> F64:
        """:func:`hull_depths_um` of the carriers ``carriers`` (a mask), their hull built once per set."""
        key = np.packbits(carriers).tobytes()
        hull = self._hulls.get(key)
        if hull is None:
            hull = self._hulls[key] = _convex_hull([(float(x), float(y)) for x, y in self.centres_um[carriers]])
        return _depths(hull, ps)

    @classmethod
    def of(cls, rig: Rig) -> ArrayTops:
        """The rig's tops (without ``[physics]``: [DAA2x2]'s 2 × 2 mm MPM and 0.2 mm stroke)."""
        if rig.physics is not None:
            w, h = rig.physics.mpm.dimensions_mm[:2]
            stroke = rig.physics.geometry.stroke_mm
        else:
            w, h, stroke = 2.0, 2.0, 0.2
        pos = np.array([a.position_mm for a in rig.array.actuators], dtype=np.float64) * 1000.0
        return cls(
            tuple(a.id for a in rig.array.actuators), pos, ((w + stroke) * 500.0, (h + stroke) * 500.0), stroke * 500.0
        )

    def _box_of(self, centre: tuple[float, float], object_um: tuple[float, float]) -> Box:
        hw, hh = object_um[0] / 2.0, object_um[1] / 2.0
        return (centre[0] - hw, centre[1] - hh, centre[0] + hw, centre[1] + hh)

    def under(self, box: Box) -> npt.NDArray[np.bool_]:
        """Which MPMs carry a footprint ``box`` (x0, y0, x1, y1): its top's centre covered wherever it rests."""
        c, s = self.centres_um, self.half_stroke_um
        return (c[:, 0] - s >= box[0]) & (c[:, 0] + s <= box[2]) & (c[:, 1] - s >= box[1]) & (c[:, 1] + s <= box[3])

    def touched(self, box: Box) -> npt.NDArray[np.bool_]:
        """Which tops ``box`` touches at all (closed)."""
        c, (hx, hy) = self.centres_um, self.half_um
        return (c[:, 0] + hx >= box[0]) & (c[:, 0] - hx <= box[2]) & (c[:, 1] + hy >= box[1]) & (c[:, 1] - hy <= box[3])

    def mask(self, box: Box) -> int:
        """The tops ``box`` touches, as a bit mask (bit k: actuator k in rig order)."""
        out = 0
        for k in np.flatnonzero(self.touched(box)):
            out |= 1 << int(k)
        return out

    def driven(self, centre: tuple[float, float], object_um: tuple[float, float]) -> list[str]:
        """The actuators driven to move an object at ``centre``: every MPM its footprint touches, rig order."""
        return [self.ids[k] for k in np.flatnonzero(self.touched(self._box_of(centre, object_um)))]

    def carriers(self, centre: tuple[float, float], object_um: tuple[float, float]) -> list[str]:
        """The actuators that carry the object at ``centre``."""
        return [self.ids[k] for k in np.flatnonzero(self.under(self._box_of(centre, object_um)))]

    def carried(self, centre: tuple[float, float], object_um: tuple[float, float]) -> bool:
        """Whether the object at ``centre`` rests determinately on its MPMs (module docstring)."""
        under = self.under(self._box_of(centre, object_um))
        if int(under.sum()) < MIN_SUPPORTS:
            return False
        return bool(self.hull_depths_um(under, np.array([centre], dtype=np.float64))[0] >= HULL_MARGIN_UM)


def hull_depth_um(points: F64, p: tuple[float, float]) -> float:
    """How far ``p`` lies inside the convex hull of ``points`` (µm; ≤ 0: outside, on it, or a degenerate hull)."""
    return float(hull_depths_um(points, np.array([p], dtype=np.float64))[0])


def hull_depths_um(points: F64, ps: F64) -> F64:
    """:func:`hull_depth_um` of many points ``ps`` ``(m, 2)`` in one hull (built once)."""
    return _depths(_convex_hull([(float(x), float(y)) for x, y in points]), ps)


def _depths(hull: list[tuple[float, float]], ps: F64) -> F64:
    if len(hull) < 3:
        return np.full(ps.shape[0], -math.inf)  # collinear: no area to stand on
    depth = np.full(ps.shape[0], math.inf)
    for (ax, ay), (bx, by) in zip(hull, hull[1:] + hull[:1], strict=True):
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        # counter-clockwise hull: inside is to the left of every edge
        depth = np.minimum(depth, (ex * (ps[:, 1] - ay) - ey * (ps[:, 0] - ax)) / length)
    return depth


def _convex_hull(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Andrew's monotone chain, counter-clockwise, collinear points dropped."""
    pts = sorted(set(pts))
    if len(pts) < 3:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 1e-9:
            lower.pop()
        lower.append(q)
    upper: list[tuple[float, float]] = []
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 1e-9:
            upper.pop()
        upper.append(q)
    return lower[:-1] + upper[:-1]
