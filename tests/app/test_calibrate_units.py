"""The calibration wizard's page side without a browser: the level seconds a page may ask for."""

from __future__ import annotations

import math

import pytest

from app.console.calibrate import LEVEL_S, level_seconds
from backend.runtime.calibration import DEFAULT_SECONDS, SECONDS


def test_the_pages_range_is_the_backends():
    assert (LEVEL_S[0], LEVEL_S[1]) == SECONDS and LEVEL_S[2] == DEFAULT_SECONDS


@pytest.mark.parametrize("value, expected", [
    (6, 6.0), (6.5, 6.5), ("8", 8.0), (0, LEVEL_S[0]), (-1e9, LEVEL_S[0]), (1e9, LEVEL_S[1]),
    (math.nan, LEVEL_S[2]), (math.inf, LEVEL_S[2]), (-math.inf, LEVEL_S[2]), (None, LEVEL_S[2]),
    ("ten", LEVEL_S[2]), (True, LEVEL_S[2]), ([6], LEVEL_S[2]), (10**400, LEVEL_S[2]),
])
def test_a_browsers_level_seconds_are_always_a_number_the_backend_takes(value, expected):
    got = level_seconds(value)
    assert got == expected
    assert SECONDS[0] <= got <= SECONDS[1]
