"""What the plant remembers of what it played: the full time series, the plates' trail, and their touches.

Both are kept in :class:`Rows` stores bounded in device time; the trail drops the rows inside
a stretch where the plate stood still, so a day-long run's report stays small.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
UM = 1e-6


class Rows:
    """Rows of named columns in device-time order, in contiguous arrays; the oldest dropped beyond ``window_s``.

    Why contiguous arrays and not one array per played block: in real time the card hands the
    plant a block every few milliseconds, often of one history row, and a list of small arrays
    costs several times its data in object overhead. Here appends are amortised (the arrays
    double when full), dropped rows are only an offset until they are half the store (then
    the rest moves down), and the arrays shrink when a quarter full: memory follows what is
    kept, not what was ever played.

    Args:
        shapes: Each column's shape per row (``()`` for a scalar); ``t_s`` (device time) is implicit.
        window_s: Rows older than this before the newest are dropped.
    """

    _MIN_CAPACITY = 1024

    def __init__(self, shapes: dict[str, tuple[int, ...]], window_s: float) -> None:
        self._shapes = {"t_s": (), **shapes}
        self.window_s = window_s
        self._cols: dict[str, F64] = {k: np.empty((0, *sh)) for k, sh in self._shapes.items()}
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def capacity(self) -> int:
        """Rows the arrays can hold now (what the store costs in memory)."""
        return int(self._cols["t_s"].shape[0])

    def column(self, name: str) -> F64:
        """The kept rows of one column (a view: copy it to keep it)."""
        return self._cols[name][self._start : self._end]

    def last(self, name: str, back: int = 1) -> F64:
        """The ``back``-th newest row of a column (1: the newest)."""
        row: F64 = self._cols[name][self._end - back]
        return row

    def drop_newest(self) -> None:
        """Forget the newest row (it is replaced by the next one appended)."""
        self._end -= 1

    def append(self, cols: dict[str, F64]) -> None:
        """Add rows (every column, ``t_s`` included, with the same number of rows), then apply the window."""
        n = int(cols["t_s"].shape[0])
        if n == 0:
            return
        self._reserve(n)
        for k, arr in self._cols.items():
            arr[self._end : self._end + n] = cols[k]
        self._end += n
        self.forget_before(float(self._cols["t_s"][self._end - 1]) - self.window_s, anchor=False)

    def forget_before(self, t_s: float, *, anchor: bool = True) -> None:
        """Drop rows older than ``t_s``; with ``anchor`` keep the newest of them (to interpolate from)."""
        t = self.column("t_s")
        older = int(np.searchsorted(t, t_s, side="left"))
        if anchor and older > 0 and (older == t.shape[0] or t[older] > t_s):
            older -= 1
        self._start += older
        if self._start == self._end:
            self._start = self._end = 0
        if self.capacity > self._MIN_CAPACITY and len(self) < self.capacity // 4:
            self._resize(max(self._MIN_CAPACITY, 2 * len(self)))

    def _reserve(self, n: int) -> None:
        if self._end + n <= self.capacity:
            return
        if len(self) + n <= self.capacity // 2:
            # half the store is free once the dropped rows are gone: move down (a move of the kept
            # rows every half-store of appends, so each appended row costs a bounded copy)
            self._resize(self.capacity)
        else:
            self._resize(max(self._MIN_CAPACITY, 2 * (len(self) + n)))

    def _resize(self, capacity: int) -> None:
        kept = len(self)
        for k, arr in self._cols.items():
            new = arr if capacity == arr.shape[0] else np.empty((capacity, *self._shapes[k]))
            new[:kept] = arr[self._start : self._end]
            self._cols[k] = new
        self._start, self._end = 0, kept


class PlantHistory:
    """The full time series (MPMs, coil currents, normal forces, plates), the plates' trail and their touches.

    Args:
        actuators: How many MPMs each row of the full time series holds.
        plates: How many plates each row holds.
        detail_s: Device seconds of the full time series kept.
        trail_s: Device seconds of the plates' trail (and of their touches) kept.
    """

    def __init__(self, actuators: int, plates: int, detail_s: float, trail_s: float) -> None:
        n = actuators
        shapes = {"plate_m": (plates, 2), "mpm_m": (n, 2), "coil_a": (n, 2), "normal_n": (n,)}
        self._detail = Rows(shapes, detail_s)
        self._trail = Rows({"plate_m": (plates, 2)}, trail_s)
        self._touches = Rows({"pair": (2,), "at_m": (2,)}, trail_s)

    def append(self, block: dict[str, F64]) -> None:
        """Add one played block's rows (``t_s``, ``plate_m``, ``mpm_m``, ``coil_a``, ``normal_n``, ``touches``)."""
        self._detail.append({k: block[k] for k in ("t_s", "plate_m", "mpm_m", "coil_a", "normal_n")})
        self._append_trail(block["t_s"], block["plate_m"])
        touched = block.get("touches")
        if touched is not None and touched.shape[0] > 0:
            self._touches.append({"t_s": touched[:, 0], "pair": touched[:, 1:3], "at_m": touched[:, 3:5]})

    def _append_trail(self, t: F64, plate: F64) -> None:
        """Add history rows to the plate's trail, without the rows inside a stretch where the plate stood still.

        Such a row equals the rows on both sides of it, so linear interpolation between the
        stretch's ends (:meth:`.ArrayPlant.positions_at_um`) gives it back exactly; the trail is the same
        however the played samples were cut into blocks.
        """
        n = t.shape[0]
        if n == 0:
            return
        tr = self._trail
        if (
            len(tr) >= 2
            and np.array_equal(tr.last("plate_m"), tr.last("plate_m", 2))
            and np.array_equal(plate[0], tr.last("plate_m"))
        ):
            tr.drop_newest()  # the last block's end row is inside a still stretch after all
        same_prev = np.empty(n, dtype=bool)
        same_prev[1:] = np.all(plate[1:] == plate[:-1], axis=(1, 2))
        same_prev[0] = len(tr) > 0 and bool(np.array_equal(plate[0], tr.last("plate_m")))
        same_next = np.zeros(n, dtype=bool)
        same_next[:-1] = same_prev[1:]  # the newest row is kept: nothing follows it yet
        keep = ~(same_prev & same_next)
        tr.append({"t_s": t[keep], "plate_m": plate[keep]})

    def forget_before(self, t_s: float) -> None:
        """Drop the rows older than device time ``t_s`` (one row before it is kept, to interpolate from)."""
        self._detail.forget_before(t_s)
        self._trail.forget_before(t_s)
        self._touches.forget_before(t_s, anchor=False)

    def rows(self) -> dict[str, int]:
        """Rows kept and rows allocated, of the full time series and of the plate's trail (what they cost)."""
        return {
            "detail": len(self._detail),
            "detail_capacity": self._detail.capacity,
            "trail": len(self._trail),
            "trail_capacity": self._trail.capacity,
        }

    def trail_um(self, plate_start_m: F64, plate: int = 0) -> tuple[F64, F64, F64]:
        """One plate's trail: ``(t_s, x_um, y_um)`` relative to its start ``plate_start_m``."""
        tr = self._trail
        t = tr.column("t_s").copy()
        p = (tr.column("plate_m")[:, plate] - plate_start_m) / UM
        return t, p[:, 0].copy(), p[:, 1].copy()

    def touches(self) -> tuple[F64, F64, F64]:
        """Each first touch of two plates kept: ``(t_s, pairs (n, 2) plate indices, at_m (n, 2) contact point)``."""
        tt = self._touches
        return tt.column("t_s").copy(), tt.column("pair").copy(), tt.column("at_m").copy()

    def detail(self, plate_start_m: F64) -> dict[str, F64]:
        """The full time series, the plates relative to their starts ``plate_start_m`` (plates, 2).

        ``plate_um`` is the first plate's (rows, 2), ``plates_um`` every plate's (rows, plates, 2).
        """
        d = self._detail
        plates = (d.column("plate_m") - plate_start_m) / UM
        return {
            "t_s": d.column("t_s").copy(),
            "plate_um": plates[:, 0].copy(),
            "plates_um": plates,
            "mpm_um": d.column("mpm_m") / UM,
            "coil_a": d.column("coil_a").copy(),
            "glass_normal_n": d.column("normal_n").copy(),
        }
