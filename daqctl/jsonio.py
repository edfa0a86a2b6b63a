"""The one strict JSON reader: every JSON document entering daqctl is read here, one way only.

:func:`loads_strict` refuses duplicate keys (``json.loads`` keeps the last one silently), ``NaN`` and
``Infinity``, and every syntax error, with a located :class:`~daqctl.errors.Problem`.
How: docs/internals/client.md."""

from __future__ import annotations

import json
import json.decoder
import json.scanner
import re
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
    except ValueError:  # NaN / Infinity (json.JSONDecodeError, a ValueError too, is caught above)
        try:
            loc, name, line, col = _locate_constant(s)
        except RecursionError:  # the locating parser needs ~3 frames a level, the C one 1
            raise _too_deep_to_locate(source, "NaN or Infinity, which JSON does not allow,", "input.json") from None
        message = f"not valid JSON: {name} is not a number JSON allows (line {line}, column {col})"
        raise JsonInputError(
            f"{source}: {loc or 'document'}: {message}",
            [Problem(loc=loc, message=message, value=name)],
            code="input.json",
        ) from None
    except RecursionError:
        raise JsonInputError(
            f"{source}: not valid JSON: nested too deeply",
            [Problem(loc="", message="not valid JSON: nested too deeply")],
            code="input.json",
        ) from None
    try:
        loc, key, line, col = _locate_duplicate(s)
    except RecursionError:
        raise _too_deep_to_locate(source, "a key that appears twice in one object", "input.duplicate_key") from None
    message = f"key {key!r} appears twice in one object (line {line}, column {col}); JSON must read one way only"
    raise JsonInputError(
        f"{source}: {loc}: {message}", [Problem(loc=loc, message=message, value=key)], code="input.duplicate_key"
    )


def _too_deep_to_locate(source: str, what: str, code: str) -> JsonInputError:
    """Refused all the same, unlocated: the document nests deeper than the locating pass can follow."""
    message = f"the document has {what} and nests too deeply to say where; JSON must read one way only"
    return JsonInputError(f"{source}: {message}", [Problem(loc="", message=message)], code=code)


class _Object:
    """A decoded object that keeps every pair and where each key starts (the locating pass only)."""

    __slots__ = ("pairs", "positions")

    def __init__(self, pairs: list[tuple[str, Any]], positions: list[int]) -> None:
        self.pairs = pairs
        self.positions = positions


class _Constant:
    """``NaN``, ``Infinity`` or ``-Infinity`` as the locating pass met it."""

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name


def _located_tree(s: str, *, constants: bool) -> Any:
    """The document decoded by the stdlib's pure-Python parser, keeping where things start.

    Objects become :class:`_Object` (every pair, with where each key starts); with
    ``constants``, ``NaN``/``Infinity`` become :class:`_Constant` instead of being refused.
    Slow: only run once the fast pass has found something to locate.
    """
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
    if constants:
        decoder.parse_constant = _Constant
    decoder.scan_once = json.scanner.py_make_scanner(decoder)  # type: ignore[attr-defined]  # idem
    return decoder.decode(s)


#: A JSON string (skipped) or a constant JSON does not have, in the text.
_STRING_OR_CONSTANT = re.compile(r'"(?:[^"\\]|\\.)*"|(-?Infinity|NaN)')


def _line_col(s: str, pos: int) -> tuple[int, int]:
    return s.count("\n", 0, pos) + 1, pos - (s.rfind("\n", 0, pos) + 1) + 1


def _locate_duplicate(s: str) -> tuple[str, str, int, int]:
    """Key path, key, line and column of the first duplicate key (document order)."""
    tree = _located_tree(s, constants=False)
    found = _first_duplicate(tree, "")
    assert found is not None, "the fast pass saw a duplicate key"
    loc, key, pos = found
    line, col = _line_col(s, pos)
    return loc, key, line, col


def _locate_constant(s: str) -> tuple[str, str, int, int]:
    """Key path, name, line and column of the first ``NaN``/``Infinity`` (document order).

    The path comes from the decoded tree; the position from the text: the first constant
    outside a string there is the same one (objects keep their pairs in text order).
    """
    found = _first_constant(_located_tree(s, constants=True), "")
    assert found is not None, "the fast pass saw a constant"
    loc, const = found
    pos = next(m.start(1) for m in _STRING_OR_CONSTANT.finditer(s) if m.group(1) is not None)
    line, col = _line_col(s, pos)
    return loc, const.name, line, col


def _first_constant(node: Any, path: str) -> tuple[str, _Constant] | None:
    if isinstance(node, _Constant):
        return path, node
    children: list[tuple[str, Any]] = []
    if isinstance(node, _Object):
        children = [((f"{path}.{key}" if path else key), value) for key, value in node.pairs]
    elif isinstance(node, list):
        children = [(f"{path}[{i}]", value) for i, value in enumerate(node)]
    for child_path, value in children:
        found = _first_constant(value, child_path)
        if found is not None:
            return found
    return None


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
