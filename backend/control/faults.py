"""Fault bits of a tick, as telemetry carries them. Imports nothing, so any process can read them.

====  ================  =====================================================  =======
bit   name              meaning                                                latched
====  ================  =====================================================  =======
1     non_finite        NaN or infinity in a measurement, estimate or command  yes
2     plant_timeout     no fresh measurement within the plant's timeout        yes
4     deadman           armed, no heartbeat: the reference returned to hover   no
8     killed            kill pressed: motors off until armed                   yes
16    saturated         a motor command was clamped this tick                  no
32    stalled           the loop woke later than the plant's timeout           yes
64    plant_fault       implausible encoder samples, or a second publisher     yes
====  ================  =====================================================  =======

Latched faults hold 0 V until an explicit arm clears them.
"""

F_NON_FINITE, F_PLANT_TIMEOUT, F_DEADMAN, F_KILLED, F_SATURATED, F_STALLED, F_PLANT_FAULT = \
    (1 << i for i in range(7))
FAULT_NAMES: dict[int, str] = {F_NON_FINITE: "non_finite", F_PLANT_TIMEOUT: "plant_timeout",
                               F_DEADMAN: "deadman", F_KILLED: "killed", F_SATURATED: "saturated",
                               F_STALLED: "stalled", F_PLANT_FAULT: "plant_fault"}
LATCHING = F_NON_FINITE | F_PLANT_TIMEOUT | F_KILLED | F_STALLED | F_PLANT_FAULT


def fault_names(flags: int) -> list[str]:
    """The names of the bits set in ``flags``, in bit order."""
    return [name for bit, name in FAULT_NAMES.items() if flags & bit]


def fault_bits_text() -> str:
    """``1 non_finite, 2 plant_timeout, ...``: the table as the telemetry message documents it."""
    return ", ".join(f"{bit} {name}" for bit, name in FAULT_NAMES.items())
