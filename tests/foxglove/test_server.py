"""``helilab foxglove`` over the Foxglove WebSocket protocol: live telemetry, parameters, replay control."""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from backend.bus import keys
from backend.bus.schemas import channel_spec
from backend.bus.telemetry import unpack_telemetry
from tests.foxglove.wsclient import FoxgloveClient
from tests.labproc import Client, Lab, reserve_port, helilab, stop, wait_for

RIG = keys.RigKeys("default")


def serve(endpoint: str, *extra: str) -> tuple[object, int]:
    port = reserve_port()
    proc = helilab("foxglove", "--connect", endpoint, "--port", str(port), *extra)
    return proc, port


async def connected(port: int) -> FoxgloveClient:
    deadline = time.monotonic() + 30
    while True:
        try:
            c = await FoxgloveClient.connect(port)
            await c.until(lambda: c.info, 10, "the server's info")
            return c
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)


@pytest.fixture(scope="module")
def lab(bus_tier):
    lab = Lab("sim")
    proc, port = serve(lab.endpoint, "--allow-tuning")
    try:
        yield lab, port
    finally:
        log = stop(proc)
        lab.close()
        assert "Traceback" not in log, log


def test_live_telemetry_at_the_loop_rate_with_the_recordings_schemas(lab):
    _, port = lab

    async def run():
        c = await connected(port)
        try:
            assert "parameters" in c.info["capabilities"] and "clientPublish" not in c.info["capabilities"]
            await c.subscribe(RIG.telemetry, 1)
            await c.subscribe(RIG.key("tf"), 2)
            await c.subscribe(RIG.key("scene"), 3)
            await c.until(lambda: 3 in c.data, 3, "the scene, sent to a new subscriber at once")
            await c.until(lambda: len(c.data.get(1, [])) > 1500, 30, "telemetry")
            return c.channels, list(c.data[1]), list(c.data.get(2, []))
        finally:
            await c.close()

    channels, tel, tf = asyncio.run(run())
    spec = channel_spec("telemetry")
    ch = channels[RIG.telemetry]
    assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (spec.schema_name, "cdr", "ros2msg")
    assert ch["schema"] == spec.schema_data.decode()
    assert channels[RIG.key("tf")]["schemaName"] == "foxglove.FrameTransforms"
    assert channels[RIG.key("scene")]["schemaName"] == "foxglove.SceneUpdate"
    seq = np.array([unpack_telemetry(p).seq for _, p, _ in tel])
    gaps = np.diff(seq)
    assert np.all(gaps > 0), "out of order"
    # The bus drops rather than stall the loop (congestion control "drop"), so on a loaded machine
    # a few batches of ticks are lost on the way to this server: most arrive, and no hole
    # is as long as half a second (a relay that stopped).
    holes = np.unique(gaps, return_counts=True)
    assert len(seq) / (seq[-1] - seq[0] + 1) > 0.85, f"ticks missing: {holes}"
    assert gaps.max() <= 250, f"a hole of {gaps.max()} ticks (0.5 s) or more: {holes}"
    # messages per second of wall time: the loop's rate (500 Hz), not a trickle; loose for a busy machine
    wall = tel[-1][2] - tel[0][2]
    assert len(tel) / wall > 0.5 * 500, (len(tel), wall)
    assert tf and len(tf) / wall > 0.5 * 30, (len(tf), wall)


def test_parameters_show_the_design_and_a_set_changes_the_backends_gains(lab):
    the_lab, port = lab
    new_q = [20.0, 10.0, 200.0, 10.0, 100.0]

    async def run():
        c = await connected(port)
        try:
            before = await c.parameters([], "all")
            await c.set_parameters({"config.lqr_i.q": new_q}, "set1")
            n = 0
            while True:
                n += 1
                after = await c.parameters(["config.lqr_i.q", "design.lqr_i.K"], f"after{n}")
                if after["config.lqr_i.q"] == new_q or n > 100:
                    return before, after, c.statuses()
                await asyncio.sleep(0.1)
        finally:
            await c.close()

    before, after, statuses = asyncio.run(run())
    for name in ("config.mode", "config.lqr.q", "config.lqr.r", "config.pd.kpp", "design.lqr.K", "design.lqr.poles",
                 "design.lqr_i.K", "design.observer.L", "design.closed_loop.poles", "design.K1"):
        assert name in before, name
    assert after["config.lqr_i.q"] == new_q, statuses
    assert not np.allclose(after["design.lqr_i.K"], before["design.lqr_i.K"])
    ok, reply = the_lab.client.query(RIG.config)                    # the backend itself flies the new gains
    assert ok and reply["config"]["lqr_i"]["q"] == new_q
    np.testing.assert_allclose(reply["design"]["lqr_i"]["K"], after["design.lqr_i.K"])


@pytest.mark.parametrize("params,error", [
    ({"config.lqr.r": [0.0, 1.0]}, r"r_not_pd"),                    # the service's own validation
    ({"config.mode": "hover"}, r"config: .*mode"),
    ({"design.lqr.K": [1.0]}, r"read only"),
    ({"config.nonsense": 1.0}, r"unknown parameter"),
])
def test_a_rejected_parameter_comes_back_as_a_status_with_the_error(lab, params, error):
    the_lab, port = lab
    ok, before = the_lab.client.query(RIG.config)

    async def run():
        c = await connected(port)
        try:
            await c.set_parameters(params, "bad")
            await c.until(lambda: any(s["level"] == 2 for s in c.statuses()), 15, "an error status")
            return [s["message"] for s in c.statuses() if s["level"] == 2]
        finally:
            await c.close()

    messages = asyncio.run(run())
    assert any(re.search(error, m) for m in messages), messages
    ok, after = the_lab.client.query(RIG.config)
    assert after["config"] == before["config"] and after["version"] == before["version"]


def test_a_replay_rigs_playback_control_and_a_read_only_server(lab, tmp_path):
    """Pause, seek and speed reach the replay; without --allow-tuning a set is refused."""
    the_lab, _ = lab
    rec = helilab("record", "--connect", the_lab.endpoint, "--out", str(tmp_path))
    written: list[int] = []
    sub = the_lab.client.session.declare_subscriber(
        RIG.record_status, lambda s: written.append(json.loads(s.payload.to_bytes()).get("messages", 0)))
    try:                      # about 3 s of the loop's 500 Hz telemetry and the rest, however slow the start
        wait_for(lambda: written and written[-1] >= 1600, 60, "three seconds recorded")
    finally:
        sub.undeclare()
    path = Path(re.search(r"writing (\S+\.mcap)", stop(rec)).group(1))
    name = "replay-" + path.stem.lower()
    replay = helilab("replay", str(path), "--connect", the_lab.endpoint, "--name", name)
    watcher = Client(the_lab.endpoint, rig=name, telemetry=False)
    statuses: list[dict] = []
    watcher.session.declare_subscriber(keys.RigKeys(name).replay_status,
                                       lambda s: statuses.append(__import__("json").loads(s.payload.to_bytes())))
    try:
        wait_for(lambda: statuses, 20, "the replay's status")
        proc, port = serve(the_lab.endpoint, "--name", name)
        try:
            async def run():
                c = await connected(port)
                try:
                    assert "playbackControl" in c.info["capabilities"], c.info
                    start = int(c.info["dataStartTime"]["sec"] * 1e9 + c.info["dataStartTime"]["nsec"])
                    end = int(c.info["dataEndTime"]["sec"] * 1e9 + c.info["dataEndTime"]["nsec"])
                    await c.playback(False, 1.0, start, "from the start")          # play it again from 0 s
                    await c.until(lambda: statuses[-1]["t"] < 1.0 and not statuses[-1]["paused"], 10, "the seek")
                    await asyncio.sleep(0.2)
                    await c.subscribe(keys.RigKeys(name).telemetry, 1)
                    await c.until(lambda: len(c.data.get(1, [])) > 200, 20, "replayed telemetry")
                    stamps = [ns for ns, _, _ in c.data[1]]
                    assert all(start <= ns <= end for ns in stamps) and stamps == sorted(stamps)
                    await c.playback(True, 1.0, None, "pause")
                    await c.until(lambda: statuses[-1]["paused"], 10, "the replay paused")
                    await c.playback(False, 2.0, start + 1_000_000_000, "seek")
                    await c.until(lambda: not statuses[-1]["paused"] and statuses[-1]["speed"] == 2.0, 10,
                                  "the replay playing at 2x")
                    last = statuses[-1]
                    params = await c.parameters(["config.mode", "design.lqr.K"], "replayed")
                    await c.set_parameters({"config.pd.kpp": 5.0}, "ro")
                    await c.until(lambda: any(s["level"] == 2 for s in c.statuses()), 15, "an error status")
                    return last, params, [s["message"] for s in c.statuses()]
                finally:
                    await c.close()

            last, params, messages = asyncio.run(run())
            assert 1.0 <= last["t"] <= 3.0
            assert params["config.mode"] == "lqr_i" and len(params["design.lqr.K"]) == 2   # the recorded design
            assert any("--allow-tuning" in m for m in messages), messages
        finally:
            stop(proc)
    finally:
        watcher.close()
        stop(replay)


def test_a_taken_port_is_a_clear_error(lab):
    import socket

    the_lab, _ = lab
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        proc = helilab("foxglove", "--connect", the_lab.endpoint, "--port", str(s.getsockname()[1]))
        proc.wait(30)
        out = proc.stdout.read()
    assert proc.returncode == 2 and "pick another --port" in out and "Traceback" not in out, out
