"""RigMemo: a value derived from one rig object, computed once, kept while the rig lives."""

from __future__ import annotations

import gc

from daqctl.rig.config import Rig, load_rig_text
from daqctl.rig.memo import RigMemo
from tests.conftest import SERIES_RIG


def test_a_value_is_computed_once_per_rig_object_and_forgotten_with_it() -> None:
    made: list[str] = []

    def make(rig: Rig) -> list[str]:
        made.append(rig.name)
        return [c.name for c in rig.coils]

    memo: RigMemo[Rig, list[str]] = RigMemo(make)
    rig = load_rig_text(SERIES_RIG, "series-2")
    first = memo(rig)
    assert memo(rig) is first and made == ["series-2"]
    # the same file read again is another object: its own value (equal), computed again
    again = load_rig_text(SERIES_RIG, "series-2")
    assert memo(again) == first and memo(again) is not first and len(made) == 2
    del rig, first
    gc.collect()
    assert len(memo) == 1  # the first rig took its value with it
    assert memo(again) is memo(again) and len(made) == 2
