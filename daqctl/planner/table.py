"""Step tables: what one displacement step does, per axis, direction, holding and driving current.

The table is what the planner trusts: it never calls the physics. Read from CSV exactly as
given (no fit, no smoothing), one header line then one row per measured point, after
``# key: value`` provenance lines; the format is described in docs/internals/planner.md.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from daqctl.errors import PlanningError, Problem
from daqctl.rig import Rig

Direction = Literal["+", "-"]
Axis = Literal["x", "y"]

REQUIRED_COLUMNS = ("axis", "direction", "holding_a", "driving_a", "step_um")
OPTIONAL_COLUMNS = ("side", "spread_um", "cross_um", "cross_spread_um", "n")
COLUMNS = (
    "axis",
    "direction",
    "side",
    "holding_a",
    "driving_a",
    "step_um",
    "spread_um",
    "cross_um",
    "cross_spread_um",
    "n",
)
#: Provenance keys a table may carry; return_a and pulse_ms change how steps are made.
META_KEYS = ("source", "rig", "created", "command", "backend", "seed", "return_a", "pulse_ms", "settle_ms", "repeats")
#: A step shorter than this is "the plate did not move" (below the driving threshold).
MOTION_UM = 1.0

_META_RE = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_ ]*?)\s*:\s*(.*)$")


@dataclass(frozen=True)
class StepRow:
    """One measured (or simulated) point of the table."""

    axis: Axis
    direction: Direction
    holding_a: float
    driving_a: float
    step_um: float
    spread_um: float | None = None
    cross_um: float = 0.0
    cross_spread_um: float | None = None
    n: int | None = None
    #: The other axis's side the MPMs rest on (``None``: either).
    side: Direction | None = None

    @property
    def key(self) -> tuple[str, str, float, str]:
        """The curve this row belongs to: axis, direction, holding current, other side (``""``: either)."""
        return (self.axis, self.direction, self.holding_a, self.side or "")


@dataclass(frozen=True)
class StepTable:
    """Rows grouped in curves (axis, direction, holding), each sorted by driving current.

    Attributes:
        rows: Every row, in file order.
        meta: Provenance (``source``, ``rig``, ``created``, ``command``, ...), as written.
        return_a: Return current the steps were made with (every MPM alone, [DAA2x2] Fig. 7).
        pulse_ms: Width of the driving, holding and return pulses.
        settle_ms: 0 A after each pulse.
        digest: SHA-256 of the CSV text (identifies the table in a plan).
    """

    rows: tuple[StepRow, ...]
    meta: dict[str, str] = field(default_factory=dict)
    return_a: float = 7.0
    pulse_ms: float = 20.0
    settle_ms: float = 0.0
    digest: str = ""

    def curve(self, axis: str, direction: str, holding_a: float, side: str | None = None) -> list[StepRow]:
        """The rows of one curve, by increasing driving current (empty if the table has none).

        With ``side``: the rows for that side if the table has any, else the rows for either side.
        """
        rows = [r for r in self.rows if r.axis == axis and r.direction == direction and r.holding_a == holding_a]
        if side is not None:
            own = [r for r in rows if r.side == side]
            rows = own or [r for r in rows if r.side is None]
        return sorted(rows, key=lambda r: r.driving_a)

    def holdings(self) -> list[float]:
        """Holding currents the table has rows for."""
        return sorted({r.holding_a for r in self.rows})

    def axes(self, holding_a: float) -> list[str]:
        """Axes with rows in both directions at ``holding_a``."""
        out = []
        for axis in ("x", "y"):
            if self.curve(axis, "+", holding_a) and self.curve(axis, "-", holding_a):
                out.append(axis)
        return out

    def source(self) -> str:
        """One line saying where the table comes from."""
        return self.meta.get("source", "unknown source")

    # ---- CSV ------------------------------------------------------------------------------

    def to_csv(self) -> str:
        """The CSV text (provenance lines first); :func:`parse_step_table` reads it back unchanged."""
        out = io.StringIO()
        meta = dict(self.meta)
        meta.setdefault("return_a", _fmt(self.return_a))
        meta.setdefault("pulse_ms", _fmt(self.pulse_ms))
        if self.settle_ms:
            meta.setdefault("settle_ms", _fmt(self.settle_ms))
        for k in META_KEYS:
            if k in meta:
                out.write(f"# {k}: {meta[k]}\n")
        w = csv.writer(out, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in self.rows:
            w.writerow(
                [
                    r.axis,
                    r.direction,
                    r.side or "",
                    _fmt(r.holding_a),
                    _fmt(r.driving_a),
                    _fmt(r.step_um),
                    "" if r.spread_um is None else _fmt(r.spread_um),
                    _fmt(r.cross_um),
                    "" if r.cross_spread_um is None else _fmt(r.cross_spread_um),
                    "" if r.n is None else str(r.n),
                ]
            )
        return out.getvalue()


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _number(text: str, where: str, name: str, problems: list[Problem], *, minimum: float | None = None) -> float:
    try:
        v = float(text)
    except ValueError:
        problems.append(Problem(loc=where, message=f"{name}: {text!r} is not a number", value=text))
        return math.nan
    if not math.isfinite(v):
        problems.append(Problem(loc=where, message=f"{name}: {text!r} is not a finite number", value=text))
    elif minimum is not None and v < minimum:
        problems.append(Problem(loc=where, message=f"{name}: {v:g} is below {minimum:g}", value=v, limit=minimum))
    return v


def _optional(cell: dict[str, str], name: str, where: str, problems: list[Problem]) -> float | None:
    text = cell.get(name, "")
    if not text:
        return None
    return _number(text, where, name, problems, minimum=None if name == "cross_um" else 0.0)


def _split_meta(lines: Iterable[str], source: str, problems: list[Problem]) -> tuple[dict[str, str], list[str]]:
    meta: dict[str, str] = {}
    body: list[str] = []
    header_seen = False
    for lineno, line in enumerate(lines, start=1):
        if not header_seen and line.startswith("#"):
            m = _META_RE.match(line.rstrip("\r\n"))
            if m is not None:
                key, value = m.group(1).strip(), m.group(2).strip()
                if key not in META_KEYS:
                    problems.append(
                        Problem(
                            loc=f"{source}:{lineno}",
                            message=f"unknown provenance key {key!r} (known: {', '.join(META_KEYS)})",
                            value=key,
                        )
                    )
                elif key in meta:
                    problems.append(Problem(loc=f"{source}:{lineno}", message=f"{key!r} is given twice", value=key))
                else:
                    meta[key] = value
            body.append("\n")  # keep line numbers: an empty line where the provenance line was
            continue
        if line.strip():
            header_seen = True
        body.append(line)
    return meta, body


def parse_step_table(text: str, source: str = "<step table>") -> StepTable:
    """Read a step table from CSV text, refusing anything it cannot read one way only.

    Refused, each problem located as ``FILE:LINE``: unknown or duplicate columns, a missing
    required column, a value that is not a finite number, a negative step, an axis other than
    x/y, a direction other than +/-, two rows for the same axis, direction, holding and
    driving current, unknown provenance keys.

    Raises:
        PlanningError: with one problem per fault (``code="step_table.invalid"``).
    """
    problems: list[Problem] = []
    meta, body = _split_meta(text.splitlines(keepends=True), source, problems)
    reader = _RowReader(source, problems)
    reader.read("".join(body))
    reader.check_not_empty()
    settings = _settings(meta, source, problems)
    if problems:
        raise PlanningError(
            f"{source}: invalid step table ({len(problems)} problem(s))", problems, code="step_table.invalid"
        )
    return StepTable(
        rows=tuple(reader.rows),
        meta=meta,
        return_a=settings["return_a"],
        pulse_ms=settings["pulse_ms"],
        settle_ms=settings["settle_ms"],
        digest=hashlib.sha256(text.encode("utf-8")).hexdigest(),
    )


class _RowReader:
    """Reads the CSV body after the provenance lines: the header, then one :class:`StepRow` a line.

    Every fault is appended to ``problems``, located ``FILE:LINE``; once any is found (the
    provenance's included) the rows are still checked, but no longer kept or compared.
    """

    def __init__(self, source: str, problems: list[Problem]) -> None:
        self.source = source
        self.problems = problems
        self.header: list[str] | None = None
        self.header_line = 0
        self.rows: list[StepRow] = []
        #: Where each (axis, direction, side, holding, driving) was first given.
        self._first_line: dict[tuple[str, str, str, float, float], int] = {}

    def read(self, body: str) -> None:
        """Read every line of ``body`` (blank ones kept, so that line numbers are the file's)."""
        reader = csv.reader(io.StringIO(body))
        for fields in reader:
            lineno = reader.line_num
            if not any(f.strip() for f in fields):
                continue
            if self.header is None:
                self._read_header(fields, lineno)
                if self.problems:
                    break
                continue
            self._read_row(fields, lineno)

    def check_not_empty(self) -> None:
        """A table with no header, or no row after it, is refused (unless it was already)."""
        if self.header is None and not self.problems:
            self.problems.append(
                Problem(loc=self.source, message="no header line (axis,direction,holding_a,driving_a,step_um,...)")
            )
        elif not self.rows and not self.problems:
            self.problems.append(Problem(loc=f"{self.source}:{self.header_line}", message="no rows after the header"))

    def _read_header(self, fields: list[str], lineno: int) -> None:
        header = [f.strip() for f in fields]
        self.header = header
        self.header_line = lineno
        where = f"{self.source}:{lineno}"
        for i, name in enumerate(header):
            if name not in COLUMNS:
                self.problems.append(
                    Problem(loc=where, message=f"unknown column {name!r} (columns: {', '.join(COLUMNS)})", value=name)
                )
            elif header.index(name) != i:
                self.problems.append(Problem(loc=where, message=f"column {name!r} twice", value=name))
        for name in REQUIRED_COLUMNS:
            if name not in header:
                self.problems.append(Problem(loc=where, message=f"missing column {name!r}"))

    def _read_row(self, fields: list[str], lineno: int) -> None:
        assert self.header is not None
        where = f"{self.source}:{lineno}"
        if len(fields) != len(self.header):
            self.problems.append(Problem(loc=where, message=f"{len(fields)} fields, the header has {len(self.header)}"))
            return
        cell = {name: f.strip() for name, f in zip(self.header, fields, strict=True)}
        row = _row_of(cell, where, self.problems)
        if self.problems:
            return
        side = row.side or ""
        k = (row.axis, row.direction, side, row.holding_a, row.driving_a)
        if k in self._first_line:
            on = f" on the {side} side" if side else ""
            self.problems.append(
                Problem(
                    loc=where,
                    message=f"a second row for {row.axis}{row.direction}{on}, holding {row.holding_a:g} A, "
                    f"driving {row.driving_a:g} A (first on line {self._first_line[k]})",
                )
            )
            return
        self._first_line[k] = lineno
        self.rows.append(row)


def _row_of(cell: dict[str, str], where: str, problems: list[Problem]) -> StepRow:
    """The row its cells say, each fault appended to ``problems`` (the row is then not to be kept)."""
    axis, direction, side = cell["axis"], cell["direction"], cell.get("side", "")
    if axis not in ("x", "y"):
        problems.append(Problem(loc=where, message=f"axis: {axis!r} is not x or y", value=axis))
    if direction not in ("+", "-"):
        problems.append(Problem(loc=where, message=f"direction: {direction!r} is not + or -", value=direction))
    if side not in ("", "+", "-"):
        problems.append(Problem(loc=where, message=f"side: {side!r} is not +, - or empty", value=side))
    holding = _number(cell["holding_a"], where, "holding_a", problems, minimum=0.0)
    driving = _number(cell["driving_a"], where, "driving_a", problems, minimum=0.0)
    step = _number(cell["step_um"], where, "step_um", problems, minimum=0.0)
    spread, cross, cross_spread = (
        _optional(cell, name, where, problems) for name in ("spread_um", "cross_um", "cross_spread_um")
    )
    return StepRow(
        axis=axis,  # type: ignore[arg-type]  # checked above: kept only without a problem
        direction=direction,  # type: ignore[arg-type]  # likewise
        holding_a=holding,
        driving_a=driving,
        step_um=step,
        spread_um=spread,
        cross_um=0.0 if cross is None else cross,
        cross_spread_um=cross_spread,
        n=_count(cell.get("n", ""), where, problems),
        side=side or None,  # type: ignore[arg-type]  # likewise
    )


def _count(text: str, where: str, problems: list[Problem]) -> int | None:
    """The repetitions ``n`` (``None`` when not given)."""
    if not text:
        return None
    if not text.isdigit() or int(text) < 1:
        problems.append(Problem(loc=where, message=f"n: {text!r} is not a count ≥ 1", value=text))
        return None
    return int(text)


def _settings(meta: dict[str, str], source: str, problems: list[Problem]) -> dict[str, float]:
    """How the steps were made: ``return_a``, ``pulse_ms``, ``settle_ms`` from the provenance, else the defaults."""
    settings: dict[str, float] = {}
    for key, default, minimum in (("return_a", 7.0, 0.0), ("pulse_ms", 20.0, 0.0), ("settle_ms", 0.0, 0.0)):
        settings[key] = default
        if key in meta:
            settings[key] = _number(meta[key], f"{source}: # {key}", key, problems, minimum=minimum)
    return settings


def load_step_table(path: str | Path) -> StepTable:
    """Read a step table CSV file.

    Raises:
        PlanningError: the file is missing or invalid (``FILE:LINE: what``).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise PlanningError(f"{p}: cannot read step table: {e.strerror}", code="step_table.io") from None
    except UnicodeDecodeError as e:
        raise PlanningError(f"{p}: step table is not UTF-8 text: {e}", code="step_table.invalid") from None
    return parse_step_table(text, str(p))


def iter_curves(table: StepTable) -> Iterator[tuple[tuple[str, str, float, str], list[StepRow]]]:
    """Every curve of the table (axis, direction, holding, side) with its rows sorted by driving current."""
    for k in sorted({r.key for r in table.rows}):
        rows = [r for r in table.rows if r.key == k]
        yield k, sorted(rows, key=lambda r: r.driving_a)


def rig_step_table_path(rig: Rig, rig_path: str | Path | None) -> Path | None:
    """The step table a rig names (``[planner] step_table``), relative to the rig file's folder."""
    if rig.planner is None or rig.planner.step_table is None:
        return None
    p = Path(rig.planner.step_table)
    if not p.is_absolute() and rig_path is not None:
        p = Path(rig_path).resolve().parent / p
    return p


def resolve_step_table(rig: Rig, rig_path: str | Path | None, given: str | Path | None = None) -> StepTable:
    """The table given (CLI ``--step-table``), else the one the rig names.

    Raises:
        PlanningError: neither (the message says how to make one), or it cannot be read.
    """
    if given is not None:
        return load_step_table(given)
    p = rig_step_table_path(rig, rig_path)
    if p is None:
        raise PlanningError(
            f"rig {rig.name!r} names no step table: give one with --step-table, or set [planner] step_table "
            "in the rig (make one with: daqctl step-table --rig RIG.toml --backend sim -o steps.csv)",
            code="step_table.missing",
        )
    return load_step_table(p)
