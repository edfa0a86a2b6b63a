"""Which side of its stroke each MPM rests on, per axis: what decides whether a step first repositions."""

from __future__ import annotations

from dataclasses import dataclass

#: Where a plan brings the MPMs when their corners are unknown: where a + step starts on both axes.
HOME_CORNER = "x-y-"


@dataclass
class Sides:
    """Where the MPMs rest along each axis: how many on the − side and on the + side of their stroke.

    A + step starts from the − side (and its return phase brings each MPM back there); a − step
    from the + side. Any MPM on the other side is first repositioned ([DAA2x2] Fig. 3, Fig. 7).
    """

    x: tuple[int, int]
    y: tuple[int, int]

    @classmethod
    def from_corners(cls, corners: dict[str, str]) -> Sides:
        """Counts from corners such as ``{"A1": "x-y-"}``."""
        xm = sum(1 for c in corners.values() if c[1] == "-")
        ym = sum(1 for c in corners.values() if c[3] == "-")
        n = len(corners)
        return cls((xm, n - xm), (ym, n - ym))

    def wrong_for(self, axis: str, direction: str) -> int:
        """MPMs to reposition before a step along ``axis`` in ``direction``."""
        minus, plus = self.x if axis == "x" else self.y
        return plus if direction == "+" else minus

    def after(self, axis: str, direction: str) -> Sides:
        """The sides after a step (every MPM of that axis back on the side the step starts from)."""
        n = sum(self.x)
        on = (n, 0) if direction == "+" else (0, n)
        return Sides(on, self.y) if axis == "x" else Sides(self.x, on)

    def wall(self, axis: str) -> str:
        """The side of the *other* axis the MPMs rest on during a step along ``axis`` (majority if mixed)."""
        minus, plus = self.y if axis == "x" else self.x
        return "-" if minus >= plus else "+"

    def state(self) -> int:
        """The search's side state ``side_x*2 + side_y`` (a mixed axis counts as its majority)."""
        sx = 0 if self.x[0] >= self.x[1] else 1
        sy = 0 if self.y[0] >= self.y[1] else 1
        return sx * 2 + sy

    @classmethod
    def of_state(cls, state: int, n: int) -> Sides:
        """Uniform sides of a search state."""
        sx, sy = state // 2, state % 2
        return cls((n, 0) if sx == 0 else (0, n), (n, 0) if sy == 0 else (0, n))
