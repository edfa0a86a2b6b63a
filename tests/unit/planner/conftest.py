"""The planner's test fixtures: a planner on the 2×2 rig that trusts the measured table of test_planner."""

from __future__ import annotations

import pytest

from daqctl.planner import Planner, parse_step_table
from daqctl.rig.config import Rig


@pytest.fixture(scope="module")
def lab_planner(rig_2x2: Rig) -> Planner:
    from tests.unit.planner.test_planner import MEASURED

    return Planner(parse_step_table(MEASURED, "measured.csv"), rig_2x2)
