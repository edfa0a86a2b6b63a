"""The one strict JSON reader: every JSON document entering daqctl is read here, one way only.

Python's :func:`json.loads` resolves a duplicate key silently to its last value, so a
body with ``"current_a": 11, "current_a": 2`` plays 2 A while anything that logs or
reviews the raw text sees 11 A. It also accepts ``NaN`` and ``Infinity``, which JSON
does not have. :func:`loads_strict` refuses both, and every syntax error, with a
located :class:`~daqctl.errors.Problem` (the key path inside the document and the
line and column in the text).

The CLI reads sequence (and trajectory) files through it; the service reads request
bodies through it (a refusal is a 400).
"""

from __future__ import annotations

import json
import json.decoder
import json.scanner
from typing import Any

from daqctl.errors import JsonInputError, Problem

__all__ = ["JsonInputError", "loads_strict"]


class _DuplicateKey(Exception):
    """Raised inside the fast parse: a duplicate exists somewhere (located by a second, slower pass)."""


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        raise _DuplicateKey
    return out


def _decode_text(text: str | bytes, source: str) -> str:
    if isinstance(text, str):
        return text
    try:
        return text.decode(json.detect_encoding(text))
    except UnicodeDecodeError as e:
        raise JsonInputError(
            f"{source}: not valid JSON: not UTF-8/16/32 text ({e.reason} at byte {e.start})",
            [Problem(loc="", message=f"not valid JSON: not UTF-8/16/32 text ({e.reason} at byte {e.start})")],
            code="input.json",
        ) from None


def loads_strict(text: str | bytes, source: str = "<json>") -> Any:
    """Parse a JSON document, refusing what it cannot read one way only.

    Args:
        text: The document (bytes are decoded as JSON's UTF-8/16/32).
        source: What the text is (a file name, ``"request body"``), for the message.

    Returns:
        The decoded value (dicts, lists, str, int, float, bool, None).

    Raises:
        JsonInputError: malformed JSON (line and column), ``NaN``/``Infinity``, a document
            nested too deeply, or a duplicate key — located by its key path and position, e.g.
            ``sequence.items[0].current_a: key 'current_a' appears twice in one object (line 3, column 41)…``.
    """
    s = _decode_text(text, source)
    try:
        # The C scanner does the work; the hook only compares lengths.
        return json.loads(s, parse_constant=_reject_constant, object_pairs_hook=_unique_pairs)
    except _DuplicateKey:
        pass
    except json.JSONDecodeError as e:
        where = f"line {e.lineno}, column {e.colno}"
        raise JsonInputError(
            f"{source}: not valid JSON: {e.msg} ({where})",
            [Problem(loc="", message=f"not valid JSON: {e.msg} ({where})")],
            code="input.json",
        ) from None
    except ValueError as e:  # NaN / Infinity
        raise JsonInputError(
            f"{source}: not valid JSON: {e}", [Problem(loc="", message=f"not valid JSON: {e}")], code="input.json"
        ) from None
    except RecursionError:
        raise JsonInputError(
            f"{source}: not valid JSON: nested too deeply",
            [Problem(loc="", message="not valid JSON: nested too deeply")],
            code="input.json",
        ) from None
    loc, key, line, col = _locate_duplicate(s)
    message = f"key {key!r} appears twice in one object (line {line}, column {col}); JSON must read one way only"
    raise JsonInputError(
        f"{source}: {loc}: {message}", [Problem(loc=loc, message=message, value=key)], code="input.duplicate_key"
    )


class _Object:
    """A decoded object that keeps every pair and where each key starts (the locating pass only)."""

    __slots__ = ("pairs", "positions")

    def __init__(self, pairs: list[tuple[str, Any]], positions: list[int]) -> None:
        self.pairs = pairs
        self.positions = positions


def _locate_duplicate(s: str) -> tuple[str, str, int, int]:
    """Key path, key, line and column of the first duplicate key (document order)."""
    decoder = json.JSONDecoder(parse_constant=_reject_constant)

    def parse_object(
        s_and_end: tuple[str, int],
        strict: bool,
        scan_once: Any,
        object_hook: Any,
        object_pairs_hook: Any,
        memo: Any = None,
    ) -> tuple[_Object, int]:
        # The object parser scans each value of this object through ``scan_once``: recording
        # where each value ends finds each key, the first '"' after the previous value (only
        # whitespace and a comma lie between).
        text, after_brace = s_and_end
        positions: list[int] = []
        last_end = after_brace

        def scan_value(string: str, idx: int) -> tuple[Any, int]:
            nonlocal last_end
            positions.append(text.index('"', last_end))
            value, last_end = scan_once(string, idx)
            return value, last_end

        def hook(pairs: list[tuple[str, Any]]) -> _Object:
            return _Object(pairs, positions)

        # JSONObject and py_make_scanner: the pure-Python parser of the stdlib (stable since 2.7,
        # untyped in typeshed); the C scanner has no hook for positions.
        result: tuple[_Object, int] = json.decoder.JSONObject(  # type: ignore[attr-defined]
            s_and_end, strict, scan_value, None, hook, memo
        )
        return result

    decoder.parse_object = parse_object  # type: ignore[attr-defined]  # the pure-Python parser's hook
    decoder.scan_once = json.scanner.py_make_scanner(decoder)  # type: ignore[attr-defined]  # idem
    tree = decoder.decode(s)
    found = _first_duplicate(tree, "")
    assert found is not None, "the fast pass saw a duplicate key"
    loc, key, pos = found
    line = s.count("\n", 0, pos) + 1
    col = pos - (s.rfind("\n", 0, pos) + 1) + 1
    return loc, key, line, col


def _first_duplicate(node: Any, path: str) -> tuple[str, str, int] | None:
    if isinstance(node, _Object):
        seen: set[str] = set()
        for k, (key, value) in enumerate(node.pairs):
            if key in seen:
                return (f"{path}.{key}" if path else key), key, node.positions[k]
            seen.add(key)
            found = _first_duplicate(value, f"{path}.{key}" if path else key)
            if found is not None:
                return found
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found = _first_duplicate(value, f"{path}[{i}]")
            if found is not None:
                return found
    return None
