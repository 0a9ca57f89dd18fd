"""The recordings tests' shared session: a live simulated flight recorded by ``helilab record``."""

import json
import re
import time
from pathlib import Path

import pytest

from backend.bus import keys
from tests import tiers
from tests.labproc import Lab, helilab, stop, wait_for
from tests.recording.studio import HERE


class Recorded(tuple):
    """(path, lab) of the recorded session; ``messages``: what the recorder said it wrote."""

    messages: int


@pytest.fixture(scope="session")
def node(bus_tier) -> str:
    """Debian's node with the Studio readers' packages (``tests/recording/node_modules``)."""
    path = tiers.need_tool("node", "nodejs")
    if not (HERE / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail("the Studio reader's npm packages are missing: run 'npm ci --prefix tests/recording' "
                    "(.ci/run does)", pytrace=False)
    return path


@pytest.fixture(scope="package")
def recorded(tmp_path_factory, bus_tier):
    """A few seconds of a live simulated session (armed, flown) recorded by ``helilab record``."""
    out = tmp_path_factory.mktemp("rec")
    lab = Lab("sim")
    try:
        rec = helilab("record", "--connect", lab.endpoint, "--out", str(out))
        c = lab.client
        writing: list[bool] = []
        sub = c.session.declare_subscriber(keys.RigKeys("default").record_status,
                                           lambda s: writing.append(json.loads(s.payload.to_bytes())["recording"]))
        wait_for(lambda: any(writing), 60, "the recorder writing")     # its subscription is declared by then
        sub.undeclare()
        time.sleep(1.0)
        c.put(keys.RigKeys("default").arm, {})
        c.hold(keys.RigKeys("default").reference, {"edot_c": 0.3}, 1.5)
        c.hold(keys.RigKeys("default").joystick, {"x": 0.4, "y": -0.2, "held": True}, 1.0)
        c.query(keys.RigKeys("default").config_set, {"set": {"mode": "lqr"}})
        c.query(keys.RigKeys("default").config_set, {"set": {"lqr": {"r": [0, 1]}}})       # rejected
        time.sleep(0.5)
        log = stop(rec)                                   # SIGINT: a clean stop
        path = Path(re.search(r"writing (\S+\.mcap)", log).group(1))
        done = Recorded((path, lab))
        done.messages = int(re.search(r"(\d+) messages in", log).group(1))
        yield done
    finally:
        lab.close()
