"""The strict JSON reader: a document that can be read more than one way is refused, located."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daqctl.errors import JsonInputError, SequenceError
from daqctl.jsonio import loads_strict
from daqctl.sequences.document import parse_sequence_json


def test_a_duplicate_current_is_refused_naming_the_key_and_where() -> None:
    # json.loads would silently play the last value (2 A) while a reviewer of the text sees 11 A.
    text = '{"items": [{"type": "pulse", "coils": ["A1.x"],\n  "current_a": 11, "current_a": 2}]}'
    with pytest.raises(JsonInputError) as e:
        parse_sequence_json(text, "seq.json")
    (p,) = e.value.problems
    assert p.loc == "items[0].current_a" and p.value == "current_a"
    assert "line 2, column 20" in p.message
    assert e.value.code == "input.duplicate_key" and isinstance(e.value, SequenceError)
    assert str(e.value).startswith("seq.json: items[0].current_a: key 'current_a' appears twice")


def test_two_top_level_sequences_are_refused() -> None:
    body = '{"sequence": {"items": [{"type": "wait", "ms": 1}]}, "sequence": {"items": []}}'
    with pytest.raises(JsonInputError) as e:
        loads_strict(body, "request body")
    assert e.value.problems[0].loc == "sequence"
    assert "line 1, column 54" in e.value.problems[0].message


def test_the_first_duplicate_in_document_order_is_named() -> None:
    text = '{"a": [{"b": {"c": 1, "d": "x\\"y", "d": 2}}], "e": 1, "e": 2}'
    with pytest.raises(JsonInputError) as e:
        loads_strict(text)
    assert e.value.problems[0].loc == "a[0].b.d"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"a": NaN}', "NaN is not a number JSON allows"),
        ('{"a": -Infinity}', "-Infinity is not a number JSON allows"),
        ('{"a": [1,', "not valid JSON: Expecting value (line 1, column 10)"),
        ("[" * 100_000, "nested too deeply"),
        (b"\xff\xfe\x00", "not UTF-8/16/32"),
    ],
)
def test_what_json_does_not_allow_is_refused(text: str | bytes, needle: str) -> None:
    with pytest.raises(JsonInputError) as e:
        loads_strict(text)
    assert e.value.code == "input.json"
    assert needle in e.value.lines()[0]


@pytest.mark.parametrize(
    ("text", "loc", "where"),
    [
        ('{"sequence": {"items": [{"current_a": NaN}]}}', "sequence.items[0].current_a", "line 1, column 39"),
        ('{"s": "NaN", "x":\n  [1, -Infinity]}', "x[1]", "line 2, column 7"),
        ("[[Infinity]]", "[0][0]", "line 1, column 3"),
        ("NaN", "", "line 1, column 1"),
    ],
)
def test_a_number_json_does_not_allow_is_located(text: str, loc: str, where: str) -> None:
    with pytest.raises(JsonInputError) as e:
        loads_strict(text)
    assert e.value.problems[0].loc == loc
    assert where in e.value.problems[0].message


@pytest.mark.parametrize(("inner", "code"), [('{"a": 1, "a": 2}', "input.duplicate_key"), ("NaN", "input.json")])
def test_a_document_too_deep_to_locate_in_is_refused_all_the_same(inner: str, code: str) -> None:
    # Deep enough for the locating (pure-Python) parser to run out of stack, not the C one.
    with pytest.raises(JsonInputError) as e:
        loads_strict("[" * 500 + inner + "]" * 500, "request body")
    assert e.value.code == code
    assert "nests too deeply to say where" in e.value.problems[0].message


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=20,
)


@given(_json)
def test_any_document_without_duplicates_reads_as_json_reads_it(value: object) -> None:
    text = json.dumps(value)
    assert loads_strict(text) == json.loads(text)
    assert loads_strict(text.encode("utf-16")) == json.loads(text)
