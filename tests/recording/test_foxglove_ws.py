"""``helilab foxglove`` as @foxglove/ws-protocol's ``FoxgloveClient`` sees it, offering its default subprotocol.

``foxglove_ws.mjs`` connects offering ``foxglove.websocket.v1`` alone, subscribes to telemetry and
transforms and decodes them, and gets parameters; on a replay of the session's recording it also
pauses, seeks and changes speed, and each reply is checked against the time messages and
playback states that follow it.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time

import numpy as np
import pytest

from backend.bus import keys
from tests.labproc import Client, helilab, reserve_port, stop, wait_for
from tests.recording.studio import HERE

SCRIPT = HERE / "foxglove_ws.mjs"


def _node_args(node: str) -> list[str]:
    """Node with a global WebSocket (node 20 needs the flag, later ones have it anyway)."""
    has = subprocess.run([node, "-e", "process.exit(typeof WebSocket === 'function' ? 0 : 1)"], check=False)
    return [node] if has.returncode == 0 else [node, "--experimental-websocket"]


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), 1):
            return True
    except OSError:
        return False


def client_run(node: str, endpoint: str, mode: str, *extra: str) -> dict:
    """Serve the lab at ``endpoint`` with ``helilab foxglove`` and run the node client (``live``/``replay``)."""
    port = reserve_port()
    proc = helilab("foxglove", "--connect", endpoint, "--port", str(port), *extra)
    try:
        wait_for(lambda: _listening(port), 60, "helilab foxglove listening")
        out = subprocess.run([*_node_args(node), str(SCRIPT), str(port), mode], capture_output=True, text=True,
                             timeout=180, check=False)
    finally:
        log = stop(proc)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in log, log
    got = json.loads(out.stdout)
    assert got["errors"] == [], got["errors"]
    return got


def _check_stream(got: dict) -> None:
    assert got["protocol"] == "foxglove.websocket.v1" == got["offered"][0] and len(got["offered"]) == 1
    seq = np.array([s for s, _, _ in got["telemetry"]])
    assert len(seq) > 200 and np.all(np.diff(seq) > 0)
    assert {("world", "travel"), ("travel", "elevation"), ("elevation", "pitch")} <= {tuple(f) for f in got["frames"]}
    assert isinstance(got["parameters"]["config.mode"], str) and len(got["parameters"]["design.lqr.K"]) == 2


def test_the_default_subprotocol_connects_decodes_and_reads_parameters_live(recorded, node):
    _, lab = recorded
    got = client_run(node, lab.endpoint, "live")
    _check_stream(got)
    # a live rig: no playback, and no time capability (its log times are the wall clock)
    assert "parameters" in got["capabilities"] and "time" not in got["capabilities"]
    assert "playbackControl" not in got["capabilities"] and got["times"] == []
    stamps = np.array([t for _, t, _ in got["telemetry"]])
    assert abs(stamps[-1] - time.time()) < 60          # wall-clock log times (startNs 0: seconds since 1970)


def _following(samples: list, start: float, end: float) -> list:
    """The (value, at) samples received from ``start`` to ``end`` [s of the client's clock]."""
    return [v for v, at in samples if start <= at < end]


@pytest.fixture
def replay(recorded, tmp_path):
    path, lab = recorded
    name = "replay-" + path.stem.lower()
    proc = helilab("replay", str(path), "--connect", lab.endpoint, "--name", name, "--paused", "--no-ui")
    watcher = Client(lab.endpoint, rig=name, telemetry=False)
    seen: list[dict] = []
    watcher.session.declare_subscriber(keys.RigKeys(name).replay_status,
                                       lambda s: seen.append(json.loads(s.payload.to_bytes())))
    try:
        wait_for(lambda: seen, 30, "the replay's status")
        yield lab, name, seen
    finally:
        watcher.close()
        stop(proc)


def test_a_replays_pause_seek_and_speed_replies_are_the_state_that_follows(replay, node):
    lab, name, _ = replay
    got = client_run(node, lab.endpoint, "replay", "--name", name)
    _check_stream(got)
    assert {"playbackControl", "time"} <= set(got["capabilities"]) and got["duration"] > 2.0
    r = got["replies"]
    times = [(t, at) for t, at in got["times"]]
    # pause: the reply says paused, and the position it names is where the replay stopped
    assert r["pause"]["status"] == "paused" and not r["pause"]["didSeek"]
    held = _following(times, r["pause"]["at"] + 0.3, r["seek_sent"])
    assert held and max(held) - min(held) < 1e-3, held
    assert abs(held[0] - r["pause"]["t"]) < 0.3, (held[0], r["pause"])
    # seek while paused: the reply is at the target, and so is every time message after it
    assert (r["seek"]["status"], r["seek"]["didSeek"]) == ("paused", True)
    assert abs(r["seek"]["t"] - 1.0) < 1e-6
    held = _following(times, r["seek"]["at"] + 0.3, r["speed_sent"])
    assert held and all(abs(t - 1.0) < 1e-3 for t in held), held
    # play at 2x: the reply says so, the position moves on from 1 s, and no later state disagrees
    assert (r["speed"]["status"], r["speed"]["speed"]) == ("playing", 2.0)
    moving = _following(times, r["speed"]["at"] + 0.3, got["now"])
    assert moving and max(moving) > 1.2, moving
    later = [s for s in got["states"] if s["at"] > r["speed"]["at"]]
    assert all(s["speed"] == 2.0 and s["status"] in ("playing", "ended") for s in later), later
    before = [s for s in got["states"] if r["pause"]["at"] < s["at"] < r["speed_sent"]]
    assert all(s["status"] == "paused" for s in before), before
