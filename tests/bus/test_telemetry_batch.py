"""Telemetry batches: every tick in order, a batch when the oldest waited long enough or enough came."""

import pytest

from backend.bus.messages import MessageError
from backend.bus.telemetry import (BATCH_S, MAX_BATCH, TELEMETRY_SIZE, Batcher, last_of_batch, pack_telemetry,
                                   unpack_batch, unpack_telemetry)
from backend.control.signals import REFERENCE
from plant.signals import INPUT, OUTPUT, STATE


def tick(seq: int) -> bytes:
    return pack_telemetry(seq * 0.002, seq, 0, [0.1] * len(OUTPUT), [0.0] * len(STATE), [0.0] * len(REFERENCE),
                          [1.5] * len(INPUT), "lqr_i", "derivative", True)


def test_a_batch_is_its_ticks_in_order():
    batch = b"".join(tick(s) for s in range(5, 25))
    assert [tm.seq for tm in unpack_batch(batch)] == list(range(5, 25))
    assert unpack_telemetry(last_of_batch(batch)).seq == 24


@pytest.mark.parametrize("bad", [b"", tick(1)[:-3], tick(1) + b"\0", tick(1) * (MAX_BATCH + 1)])
def test_what_is_no_batch_is_refused(bad):
    with pytest.raises(MessageError):
        unpack_batch(bad)


def test_the_batcher_puts_when_the_oldest_has_waited_or_the_batch_is_full():
    now, out = [0.0], []
    b = Batcher(out.append, clock=lambda: now[0])
    for seq in range(10):                       # 10 ticks within the batch's time: nothing yet
        b.add(tick(seq))
        now[0] += 0.002
    b.due()
    assert out == []
    now[0] = BATCH_S                             # the oldest has waited long enough
    b.due()
    assert [tm.seq for tm in unpack_batch(out[0])] == list(range(10))
    for seq in range(10, 10 + MAX_BATCH):        # a burst: full batches at once, whatever the clock
        b.add(tick(seq))
    assert len(out) == 2 and len(out[1]) == MAX_BATCH * TELEMETRY_SIZE
    b.add(b"short")                              # not a tick: never batched
    b.flush()
    assert len(out) == 2 and b.batches == 2
