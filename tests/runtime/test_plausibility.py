"""Encoder samples are judged before use; the bridge's volts rules; a plant fault latches."""

import math

import numpy as np
import pytest

from plant.encoders import FAULT_IN_A_ROW, Plausibility, angles_to_counts, count_bounds, seq_newer
from plant.io.codec import safe_volts

DT = 0.002


def hover_counts(rig, p=0.0, e=0.0):
    return tuple(int(c) for c in angles_to_counts(np.array([p, e, 0.0]), rig))


def feed(pl, rig, n=10, t0=0.0, seq0=0):
    for k in range(n):
        assert pl.check(seq0 + k, hover_counts(rig), t0 + k * DT) is None


def test_the_rigs_range_holds_every_reachable_angle_and_rejects_far_beyond(rig):
    lo, hi = count_bounds(rig)
    for p in (-rig.pitch_limit, rig.pitch_limit):
        for e in (rig.e_min, rig.e_max):
            c = angles_to_counts(np.array([p, e, 0.0]), rig)
            assert np.all(lo <= c) and np.all(c <= hi)
    far = angles_to_counts(np.array([rig.pitch_limit + math.radians(20), 0.0, 0.0]), rig)
    assert not np.all((lo <= far) & (far <= hi))


@pytest.mark.parametrize("bad", ["range", "jump", "old_seq", "same_seq"])
def test_implausible_samples_are_dropped_and_three_in_a_row_fault(rig, bad):
    pl = Plausibility(rig)
    feed(pl, rig)
    t, seq = 10 * DT, 10
    good = hover_counts(rig)
    for k in range(FAULT_IN_A_ROW):
        counts, s = good, seq + k
        if bad == "range":
            counts = (good[0], 2**31 - 1, good[2])
        elif bad == "jump":
            counts = hover_counts(rig, p=0.5)           # 0.5 rad in 2 ms: 250 rad/s
        elif bad == "old_seq":
            s = 3
        else:
            s = 9
        why = pl.check(s, counts, t + k * DT)
        assert why is not None
        assert (pl.fault is not None) == (k == FAULT_IN_A_ROW - 1)
    assert "in a row" in pl.take_fault() and pl.take_fault() is None


def test_a_real_motion_and_a_wrapping_seq_are_accepted(rig):
    pl = Plausibility(rig)
    seq = 2**32 - 5
    for k in range(200):                                # 0.4 s, pitch swinging at 2 rad/s peak
        p = 0.3 * math.sin(2 * math.pi * 1.0 * k * DT)
        assert pl.check((seq + k) % 2**32, hover_counts(rig, p=p), k * DT) is None
    assert seq_newer(3, 2**32 - 2) and not seq_newer(2**32 - 2, 3)


def test_an_interleaved_second_stream_is_detected(rig):
    pl = Plausibility(rig)
    feed(pl, rig, n=20)
    faults = []
    for k in range(20):                                 # a second publisher with its own seq and counts
        pl.check(20 + k, hover_counts(rig), (20 + 2 * k) * DT)
        pl.check(5 + k, hover_counts(rig, p=0.2), (21 + 2 * k) * DT)
        faults.append(pl.take_fault())
    assert any(f is not None for f in faults)


def test_a_second_source_id_is_a_fault_at_once(rig):
    pl = Plausibility(rig)
    for k in range(5):
        assert pl.check(k, hover_counts(rig), k * DT, source="aa:1") is None
    assert pl.check(5, hover_counts(rig), 5 * DT, source="bb:1") is not None
    assert "second publisher" in pl.take_fault()


def test_after_a_silence_a_restarted_bridge_is_the_new_baseline(rig):
    pl = Plausibility(rig, resync_s=0.05)
    feed(pl, rig, n=10, seq0=1000)
    assert pl.check(0, hover_counts(rig, p=0.2), 1.0) is None       # 1 s later, seq from 0
    assert pl.fault is None


@pytest.mark.parametrize("vf,vb,out", [(24.0, -24.0, (5.0, -5.0)), (math.nan, 1.0, (0.0, 1.0)),
                                        (math.inf, -math.inf, (0.0, 0.0)), (3.0, -2.0, (3.0, -2.0))])
def test_the_bridge_clamps_and_zeroes_non_finite_volts(vf, vb, out):
    assert safe_volts(vf, vb, 5.0) == out


def test_the_bridge_resumes_only_from_zero_volts_after_its_watchdog():
    from plant.io.codec import BridgeGate

    gate = BridgeGate(5.0, watchdog_s=0.1)
    gate.receive(0, 3.0, 3.0, 0.0)
    assert gate.output(0.001) == (0.0, 0.0)            # at start: 0 V first
    gate.receive(1, 0.0, 0.0, 0.002)
    gate.receive(2, 3.0, 3.5, 0.004)
    assert gate.output(0.005) == (3.0, 3.5)
    gate.receive(1, 4.0, 4.0, 0.006)                    # an old packet
    assert gate.output(0.007) == (3.0, 3.5)
    assert gate.output(0.2) == (0.0, 0.0)               # silence: the watchdog
    gate.receive(3, 3.2, 3.2, 2.0)                      # a packet from before a stall, delivered late
    assert gate.output(2.001) == (0.0, 0.0)
    gate.receive(900, 0.0, 0.0, 2.002)                  # the loop's 0 V after its latch
    gate.receive(901, 9.0, float("nan"), 2.004)
    assert gate.output(2.005) == (5.0, 0.0)
