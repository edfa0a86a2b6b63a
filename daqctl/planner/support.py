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

import bisect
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
    #: The same keyed by the set as bits (:meth:`carried`), and the bit tables of :class:`_Bounds`.
    _bit_hulls: dict[int, list[tuple[float, float]]] = field(default_factory=dict, compare=False, repr=False)
    _bounds: dict[str, _Bounds] = field(default_factory=dict, compare=False, repr=False)

    def _bits(self, which: str) -> _Bounds:
        """The bit tables of the tops' reach: ``under`` (cavity centre ± half the stroke), ``touched`` (the
        grown top's half-size), built once."""
        got = self._bounds.get(which)
        if got is None:
            c = self.centres_um
            hx, hy = (self.half_stroke_um, self.half_stroke_um) if which == "under" else self.half_um
            got = self._bounds[which] = _Bounds(c[:, 0] - hx, c[:, 0] + hx, c[:, 1] - hy, c[:, 1] + hy)
        return got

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
        """The tops ``box`` touches, as a bit mask (bit k: actuator k in rig order): :meth:`touched`'s."""
        return self._bits("touched").inside(box, touching=True)

    def driven(self, centre: tuple[float, float], object_um: tuple[float, float]) -> list[str]:
        """The actuators driven to move an object at ``centre``: every MPM its footprint touches, rig order."""
        return self._ids(self.mask(self._box_of(centre, object_um)))

    def carriers(self, centre: tuple[float, float], object_um: tuple[float, float]) -> list[str]:
        """The actuators that carry the object at ``centre``: :meth:`under`'s."""
        return self._ids(self._bits("under").inside(self._box_of(centre, object_um), touching=False))

    def carried(self, centre: tuple[float, float], object_um: tuple[float, float]) -> bool:
        """Whether the object at ``centre`` rests determinately on its MPMs (module docstring).

        The same comparisons as :meth:`under` and the same hull depth as :meth:`hull_depths_um`, on
        integers and floats instead of arrays: the forward pass of a plan asks this of every step.
        """
        key = self._bits("under").inside(self._box_of(centre, object_um), touching=False)
        if key.bit_count() < MIN_SUPPORTS:
            return False
        hull = self._bit_hulls.get(key)
        if hull is None:
            pts = [(float(self.centres_um[k, 0]), float(self.centres_um[k, 1])) for k in _bit_indices(key)]
            hull = self._bit_hulls[key] = _convex_hull(pts)
        return _depth(hull, centre) >= HULL_MARGIN_UM

    def _ids(self, bits: int) -> list[str]:
        return [self.ids[k] for k in _bit_indices(bits)]


class _Bounds:
    """Per axis the tops' low and high edges, sorted, with the bits of the tops past each (one integer per
    set of tops): which tops a box holds (or touches) is four bisections and three ANDs."""

    def __init__(self, x0: F64, x1: F64, y0: F64, y1: F64) -> None:
        self.lo = [_Edge(x0), _Edge(y0)]
        self.hi = [_Edge(x1), _Edge(y1)]

    def inside(self, box: Box, *, touching: bool) -> int:
        """``touching``: the tops whose reach meets ``box`` (hi ≥ box low, lo ≤ box high); else those within
        it (lo ≥ box low, hi ≤ box high). Bit k: actuator k."""
        if touching:
            return (
                self.hi[0].at_least(box[0])
                & self.lo[0].at_most(box[2])
                & self.hi[1].at_least(box[1])
                & (self.lo[1].at_most(box[3]))
            )
        return (
            self.lo[0].at_least(box[0])
            & self.hi[0].at_most(box[2])
            & self.lo[1].at_least(box[1])
            & (self.hi[1].at_most(box[3]))
        )


class _Edge:
    """One edge of every top along one axis: its distinct values sorted, the bits of the tops at or past each."""

    def __init__(self, v: F64) -> None:
        vals = [float(x) for x in v]
        self.values = sorted(set(vals))
        at = {x: 0 for x in self.values}
        for k, x in enumerate(vals):
            at[x] |= 1 << k
        self.ge = [0] * (len(self.values) + 1)  # ge[i]: bits of the values[i:]
        for i in range(len(self.values) - 1, -1, -1):
            self.ge[i] = self.ge[i + 1] | at[self.values[i]]
        self.all = self.ge[0]

    def at_least(self, x: float) -> int:
        """The tops whose edge is ≥ ``x``."""
        return self.ge[bisect.bisect_left(self.values, x)]

    def at_most(self, x: float) -> int:
        """The tops whose edge is ≤ ``x``."""
        return self.all & ~self.ge[bisect.bisect_right(self.values, x)]


def _bit_indices(bits: int) -> list[int]:
    """The indices of the set bits, lowest first."""
    out = []
    while bits:
        low = bits & -bits
        out.append(low.bit_length() - 1)
        bits ^= low
    return out


def _depth(hull: list[tuple[float, float]], p: tuple[float, float]) -> float:
    """:func:`_depths` of one point, in floats (the same operations)."""
    if len(hull) < 3:
        return -math.inf
    depth = math.inf
    px, py = p
    for (ax, ay), (bx, by) in zip(hull, hull[1:] + hull[:1], strict=True):
        ex, ey = bx - ax, by - ay
        depth = min(depth, (ex * (py - ay) - ey * (px - ax)) / math.hypot(ex, ey))
    return depth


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
