"""A replay's playback in Foxglove: a request's reply is the state the request leads to."""

from __future__ import annotations

import pytest
from foxglove.websocket import PlaybackStatus

from backend.foxglove import playback

T0 = 1_700_000_000_000_000_000
PLAYING = {"t": 2.0, "duration": 10.0, "paused": False, "speed": 1.0}


def _reply(status: dict, pause: bool, speed: float, seek_ns: int | None, since_s: float = 0.0):
    cmd = playback.command(status, T0, pause, speed, seek_ns)
    return cmd, playback.state(playback.after(status, cmd, playback.position(status, since_s)), T0, "r",
                               "seek" in cmd)


def test_pause_seek_and_speed_are_reported_as_they_will_be():
    cmd, st = _reply(PLAYING, True, 1.0, None, 0.1)
    assert cmd == {"pause": True, "speed": 1.0}
    assert st.status == PlaybackStatus.Paused and st.current_time == T0 + 2_100_000_000 and not st.did_seek
    cmd, st = _reply({**PLAYING, "paused": True}, True, 1.0, T0 + 7_500_000_000)
    assert cmd["seek"] == 7.5 and st.current_time == T0 + 7_500_000_000 and st.did_seek
    assert st.status == PlaybackStatus.Paused and st.request_id == "r"
    cmd, st = _reply(PLAYING, False, 2.0, None)
    assert st.status == PlaybackStatus.Playing and st.playback_speed == 2.0 and cmd["speed"] == 2.0


def test_requests_are_held_to_the_replays_ranges_and_play_at_the_end_starts_again():
    cmd, st = _reply(PLAYING, False, 50.0, T0 + 99_000_000_000)
    assert cmd == {"pause": False, "speed": 10.0, "seek": 10.0} and st.status == PlaybackStatus.Ended
    cmd, st = _reply(PLAYING, False, 0.0, T0 - 5)
    assert cmd["seek"] == 0.0 and cmd["speed"] == 0.1 and st.current_time == T0
    ended = {**PLAYING, "t": 10.0, "paused": True}
    assert playback.state(ended, T0, None, False).status == PlaybackStatus.Ended
    _, st = _reply(ended, False, 1.0, None)
    assert st.status == PlaybackStatus.Playing and st.current_time == T0


@pytest.mark.parametrize("status,news,seek", [
    ({**PLAYING, "t": 2.1}, False, False),                      # the next 10 Hz report
    ({**PLAYING, "t": 2.1, "paused": True}, True, False),
    ({**PLAYING, "t": 2.1, "speed": 2.0}, True, False),
    ({**PLAYING, "t": 0.5}, True, True),                        # back: a seek
    ({**PLAYING, "t": 6.0}, True, True),                        # far ahead: a seek
    ({**PLAYING, "t": 2.1, "duration": 2.1}, True, False),      # the end
])
def test_a_status_is_news_when_foxglove_would_show_it_otherwise(status, news, seek):
    assert playback.change(PLAYING, status) == (news, seek)
    assert playback.change(None, status) == (True, False)


def test_a_status_sent_before_the_request_is_not_taken_for_its_outcome():
    paused = playback.after(PLAYING, {"pause": True, "speed": 1.0}, 2.05)
    assert not playback.agrees(paused, {**PLAYING, "t": 2.1}, 0.05, False)          # still playing: stale
    assert playback.agrees(paused, {**PLAYING, "t": 2.07, "paused": True}, 0.1, False)
    seek = playback.after(PLAYING, {"pause": False, "speed": 2.0, "seek": 7.0}, 2.0)
    assert not playback.agrees(seek, {**PLAYING, "t": 2.3, "speed": 2.0}, 0.1, True)    # not there yet
    assert playback.agrees(seek, {**PLAYING, "t": 7.0 + 0.5 * 2.0, "speed": 2.0}, 0.5, True)
    assert not playback.agrees(seek, {**PLAYING, "t": 7.1}, 0.1, True)               # the old speed
