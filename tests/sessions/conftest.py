"""Browser tests of a whole session on its own ``helilab up`` (short slots, several users). They sit
apart from ``tests/app`` so that package's shared lab has stopped before this one starts: two labs
flying at once on a two-core machine would slow both."""

from __future__ import annotations

import pytest

from tests.app.conftest import chromium


@pytest.fixture(scope="module")
def browser(browser_tier):
    with chromium() as b:
        yield b
