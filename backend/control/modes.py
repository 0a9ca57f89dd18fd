"""The controller modes, tabled once: every place that offers, flies, shows or sends a mode reads this.

Each :class:`Mode` of :data:`MODES` gives its name, the label the console shows, the lab part it
is, its wire index, the references it follows, whether it is rate-commanded and whether
manoeuvres may fly it, its joystick mapping and its design's wire entries.

The order of :data:`MODES` is the order people see (the console's selector, the CLI's choices);
``wire`` is the mode's index in telemetry (and so in every recording), which never changes for a
mode once given. A *rate* mode is commanded by ``edot_c`` (the table logic's gentle press on the
table, a manoeuvre's elevation-rate command); a mode that follows ``e_c`` gets a rate-limited
elevation reference and manoeuvres as an elevation profile. ``gains`` name the entries of the
mode's section of the design's wire format (``design.<mode>.<entry>``) with their kind; a mode
without gains has no design of its own (its "closed loop" is the open loop).

What is particular to a mode's law (its controller, its design's entries, its linear tracking
loop) is registered against this table by name in :data:`backend.control.designs.LAWS`; a test
holds the registry complete. This module imports nothing heavy: the console reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.control.signals import REFERENCE

AXES = ("x", "y")                        # the joystick's: x right +, y down +, each in [-1, 1]
GAIN_KINDS = ("number", "matrix", "poles")
STICK_SECTIONS = ("joystick", "feedforward")   # configuration sections a stick gain comes from


@dataclass(frozen=True)
class Stick:
    """One joystick axis's share of a mode's reference: ``reference = sign * gain * axis``."""

    reference: str     # an entry of the reference vector
    axis: str          # "x" or "y"
    gain: str          # a configuration entry, e.g. "joystick.pitch_max"
    sign: float = 1.0


@dataclass(frozen=True)
class Mode:
    """One controller mode (see the module's table)."""

    name: str
    label: str
    part: str                              # the lab's part it is, as the docs cite it
    wire: int                              # its index in telemetry; never reused
    references: tuple[str, ...]            # the reference entries it follows (the console draws these)
    rate: bool                             # commanded by edot_c
    manoeuvres: bool                       # take-off and landing may fly it
    joystick: tuple[Stick, ...]            # the stick's mapping to its reference
    gains: tuple[tuple[str, str], ...] = ()   # its design's wire entries (name, kind)
    states: tuple[str, ...] = ()           # the state its K acts on (state feedback), for tables

    @property
    def follows_e_c(self) -> bool:
        """It flies an elevation reference (rate-limited by the table logic)."""
        return "e_c" in self.references

    @property
    def designed(self) -> bool:
        """It has a design of its own (a section of the design's wire format)."""
        return bool(self.gains)


MODES: tuple[Mode, ...] = (
    Mode("feedforward", "Feed-forward (Part 1)", "1 P3", 0, ("vs_ff", "vd_ff"), rate=False, manoeuvres=False,
         joystick=(Stick("vd_ff", "x", "feedforward.k_x"), Stick("vs_ff", "y", "feedforward.k_y"))),
    Mode("pd", "PD + P (Part 2)", "2", 1, ("p_c", "e_c", "lamdot_c", "vs_ff"), rate=False, manoeuvres=True,
         joystick=(Stick("lamdot_c", "x", "joystick.travel_rate_max"),
                   Stick("e_c", "y", "joystick.elevation_max", -1.0), Stick("vs_ff", "y", "feedforward.k_y")),
         gains=(("kpp", "number"), ("kpd", "number"), ("krp", "number"), ("poles", "poles"))),
    Mode("lqr", "LQR (Part 3)", "3 P2", 2, ("p_c", "edot_c"), rate=True, manoeuvres=True,
         joystick=(Stick("p_c", "x", "joystick.pitch_max"), Stick("edot_c", "y", "joystick.edot_max", -1.0)),
         gains=(("K", "matrix"), ("P", "matrix"), ("poles", "poles")), states=("p", "pdot", "edot")),
    Mode("lqr_i", "LQR + I (Part 3)", "3 P3", 3, ("p_c", "edot_c"), rate=True, manoeuvres=True,
         joystick=(Stick("p_c", "x", "joystick.pitch_max"), Stick("edot_c", "y", "joystick.edot_max", -1.0)),
         gains=(("K", "matrix"), ("P", "matrix"), ("poles", "poles")),
         states=("p", "pdot", "edot", "gamma", "zeta")),
)


def check(modes: tuple[Mode, ...]) -> None:
    """Raise ValueError unless the table is consistent (names, wire indices, references, sticks)."""
    names = [m.name for m in modes]
    if len(set(names)) != len(names):
        raise ValueError(f"mode names repeat: {names}")
    if sorted(m.wire for m in modes) != list(range(len(modes))):
        raise ValueError(f"wire indices must be 0..{len(modes) - 1}, each once: {[m.wire for m in modes]}")
    for m in modes:
        if unknown := set(m.references) - set(REFERENCE.names):
            raise ValueError(f"mode {m.name}: unknown references {sorted(unknown)}")
        if m.rate and "edot_c" not in m.references:
            raise ValueError(f"mode {m.name}: a rate mode follows edot_c")
        if m.manoeuvres and not (m.rate or m.follows_e_c):
            raise ValueError(f"mode {m.name}: a manoeuvre needs an elevation reference (edot_c or e_c)")
        for s in m.joystick:
            if s.reference not in m.references or s.axis not in AXES or s.gain.split(".")[0] not in STICK_SECTIONS:
                raise ValueError(f"mode {m.name}: stick {s} sets no reference of the mode's from a stick gain")
        if any(kind not in GAIN_KINDS for _, kind in m.gains):
            raise ValueError(f"mode {m.name}: gain kinds are {GAIN_KINDS}")
        if m.gains and ("poles", "poles") not in m.gains:
            raise ValueError(f"mode {m.name}: a design names its closed loop's poles")


def index(modes: tuple[Mode, ...]) -> tuple[dict[str, Mode], tuple[str, ...], tuple[str, ...]]:
    """The table's look-ups: by name, the names in order, the names by wire index."""
    check(modes)
    return {m.name: m for m in modes}, tuple(m.name for m in modes), tuple(
        m.name for m in sorted(modes, key=lambda m: m.wire))


MODE, NAMES, WIRE_NAMES = index(MODES)
DEFAULT = "lqr_i"        # the lab's configuration flies it unless told otherwise
