"""What is derived from one rig object alone, computed once and kept while that rig lives.

A rig is frozen once read (as its ``cached_property`` maps already assume), so what depends on
it alone (its coils' wiring for a set of currents, its MPMs' seeded friction draws) need not be
computed again for every sequence compiled or plant built on it. The memo is keyed by the
object's identity, not its value: hashing a rig hashes every field, which costs more than most
of what is kept. A rig read again from its file is another object and starts afresh; a rig no
longer referenced takes its values with it.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import Generic, TypeVar

V = TypeVar("V")
K = TypeVar("K")


class RigMemo(Generic[K, V]):
    """``make(key)`` of each object ``key`` (a rig, a rig's section), computed on its first use and kept with it.

    Thread-safe in the way that matters here: two threads asking at once may both compute the
    value (it is the same), and one of them is kept.
    """

    def __init__(self, make: Callable[[K], V]) -> None:
        self._make = make
        self._by_id: dict[int, tuple[weakref.ref[K], V]] = {}

    def __call__(self, key: K) -> V:
        hit = self._by_id.get(id(key))
        if hit is not None and hit[0]() is key:
            return hit[1]
        value = self._make(key)
        ident = id(key)

        def forget(ref: weakref.ref[K]) -> None:
            entry = self._by_id.get(ident)
            if entry is not None and entry[0] is ref:
                del self._by_id[ident]

        self._by_id[ident] = (weakref.ref(key, forget), value)
        return value

    def __len__(self) -> int:
        return len(self._by_id)
