"""Rig parameters: Table 1 of the lab report, the rig's calibration and the derived constants.

Every rig carries its own TOML file (see ``plant/rigs/default.toml``); the derived quantities
are computed from it, never typed in.

=========  ==============================================  =========  ==========
symbol     meaning                                         unit       equation
=========  ==============================================  =========  ==========
l_c        elevation axis -> counterweight                 m          Table 1
l_h        elevation axis -> helicopter head               m          Table 1
l_p        pitch axis -> motor                             m          Table 1
m_p        motor mass (each)                               kg         Table 1
m_c        counterweight mass                              kg         Table 1
V_s*       hover voltage sum measured on the rig           V          Part 1 P4
e_off      elevation at rest below horizontal              rad        Part 1 P4
V_d trim   the V_d that holds p = 0 (the pitch imbalance)  V          calibration
K_f        thrust per volt                                 N/V        (19)
J_p        inertia about the pitch axis                    kg m^2     (13a)
J_e        inertia about the elevation axis                kg m^2     (13b)
J_lam      inertia about the travel axis                   kg m^2     (13c)
L1..L4     torque coefficients                             see (6)    (6)
K1         pitch acceleration per volt of V_d              rad/s^2/V  (18a)
K2         elevation acceleration per volt of V_s          rad/s^2/V  (18b)
K3         travel acceleration per radian of pitch         1/s^2      L4 V_s*/J_lam
=========  ==============================================  =========  ==========

The rig's soft limit on the travel rate (``[limits] travel_rate``, rad/s) is what the reference
limits allow λ̇ to reach (:mod:`backend.control.safety`).

K3 is ``L4 * V_s* / J_lam``: the report prints ``L4 / J_lam`` (-0.0889), which drops V_s*.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

RIGS_DIR = Path(__file__).parent / "rigs"


class RigFileError(ValueError):
    """A rig file is missing, malformed or holds a value out of range."""

    user_facing = True   # the command prints it and exits 2


@dataclass(frozen=True)
class EncoderSpec:
    """Counts per revolution (4X quadrature) and sign of the travel, pitch and elevation channels."""

    travel_counts: int = 8192
    pitch_counts: int = 4096
    elevation_counts: int = 4096
    travel_sign: int = 1
    pitch_sign: int = -1
    elevation_sign: int = -1


BOARD_NAME = re.compile(r"[a-z0-9_]{1,32}")
MAX_CHANNEL = 63


@dataclass(frozen=True)
class HilSpec:
    """The Quanser HIL board that flies a real rig (the rig file's ``[hil]`` table).

    Counts per revolution and signs stay in :class:`EncoderSpec` (one source for each). The
    analog output written is the motor voltage divided by ``amplifier_gain`` (1 where the
    board drives the motors' amplifier at unity), clamped to +-``dac_limit`` [V].
    """

    board_type: str = "q8_usb"
    board_id: str = "0"
    encoder_channels: tuple[int, int, int] = (0, 1, 2)   # travel, pitch, elevation
    analog_channels: tuple[int, int] = (0, 1)            # front, back motor
    amplifier_gain: float = 1.0                          # motor V per DAC V
    dac_limit: float = 10.0                              # V, the board's analog output range
    watchdog_s: float = 0.1                              # s, the board zeroes its outputs after this

    def __post_init__(self) -> None:
        if not BOARD_NAME.fullmatch(self.board_type):
            raise RigFileError(f"[hil] board_type must be 1-32 of a-z, 0-9, _, got {self.board_type!r}")
        if not (0 < len(self.board_id) <= 64 and self.board_id.isprintable()):
            raise RigFileError(f"[hil] board_id must be 1-64 printable characters, got {self.board_id!r}")
        for name, chans, n in (("encoder_channels", self.encoder_channels, 3),
                               ("analog_channels", self.analog_channels, 2)):
            if (len(chans) != n or len(set(chans)) != n
                    or not all(isinstance(c, int) and 0 <= c <= MAX_CHANNEL for c in chans)):
                raise RigFileError(f"[hil] {name} must be {n} distinct channel numbers in 0..{MAX_CHANNEL}, "
                                   f"got {list(chans)!r}")
        for name, lo, hi in (("amplifier_gain", 0.01, 100.0), ("dac_limit", 0.1, 100.0), ("watchdog_s", 0.01, 1.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise RigFileError(f"[hil] {name} must lie in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class HeliParams:
    """Physical parameters and calibration of one rig (SI units, angles in rad)."""

    name: str = "default"
    l_c: float = 0.46
    l_h: float = 0.66
    l_p: float = 0.175
    m_p: float = 0.72
    m_c: float = 1.92
    g: float = 9.81
    v_s_star: float = 6.88
    e_off: float = math.radians(29.5)
    p_off: float = 0.0
    v_d_trim: float = 0.0             # V, the V_d that holds p = 0 at hover (the pitch imbalance)
    v_max: float = 5.0
    pitch_limit: float = math.radians(32.0)
    elevation_span: float = math.radians(63.5)
    travel_rate: float = 1.0          # rad/s, soft limit on |lamdot|
    encoders: EncoderSpec = field(default_factory=EncoderSpec)
    hil: HilSpec = field(default_factory=HilSpec)

    def __post_init__(self) -> None:
        for name in ("l_c", "l_h", "l_p", "m_p", "m_c", "g", "v_s_star", "v_max",
                     "pitch_limit", "elevation_span", "travel_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise RigFileError(f"rig parameter {name} must be a positive finite number, got {value!r}")
        if not (math.isfinite(self.e_off) and math.isfinite(self.p_off)):
            raise RigFileError("rig offsets e_off and p_off must be finite")
        if not (math.isfinite(self.v_d_trim) and abs(self.v_d_trim) <= self.v_max):
            raise RigFileError(f"[calibration] v_d_trim must be a finite number within +-v_max, got {self.v_d_trim!r}")
        if self.l2 >= 0:
            raise RigFileError(
                f"L2 = {self.l2:.4f} N m >= 0: the head must be heavier than the counterweight "
                "for a positive hover voltage")

    # --- derived constants, eq. (6), (13), (18), (19) -------------------------------------
    @property
    def l2(self) -> float:
        """L2 = l_c m_c g - 2 l_h m_p g [N m], eq. (6b)."""
        return self.l_c * self.m_c * self.g - 2.0 * self.l_h * self.m_p * self.g

    @property
    def k_f(self) -> float:
        """Thrust per volt from the hover voltage [N/V], eq. (19)."""
        return -self.l2 / (self.v_s_star * self.l_h)

    @property
    def j_p(self) -> float:
        """Inertia about the pitch axis [kg m^2], eq. (13a)."""
        return 2.0 * self.m_p * self.l_p**2

    @property
    def j_e(self) -> float:
        """Inertia about the elevation axis [kg m^2], eq. (13b)."""
        return self.m_c * self.l_c**2 + 2.0 * self.m_p * self.l_h**2

    @property
    def j_lam(self) -> float:
        """Inertia about the travel axis [kg m^2], eq. (13c)."""
        return self.m_c * self.l_c**2 + 2.0 * self.m_p * (self.l_h**2 + self.l_p**2)

    @property
    def l1(self) -> float:
        """L1 = l_p K_f [N m/V], eq. (6a)."""
        return self.l_p * self.k_f

    @property
    def l3(self) -> float:
        """L3 = l_h K_f [N m/V], eq. (6c)."""
        return self.l_h * self.k_f

    @property
    def l4(self) -> float:
        """L4 = -l_h K_f [N m/V], eq. (6d)."""
        return -self.l_h * self.k_f

    @property
    def k1(self) -> float:
        """K1 = L1/J_p [rad/s^2 per V of V_d], eq. (18a)."""
        return self.l1 / self.j_p

    @property
    def k2(self) -> float:
        """K2 = L3/J_e [rad/s^2 per V of V_s], eq. (18b)."""
        return self.l3 / self.j_e

    @property
    def k3(self) -> float:
        """K3 = L4 V_s*/J_lam [1/s^2]: travel acceleration per radian of pitch at hover."""
        return self.l4 * self.v_s_star / self.j_lam

    @property
    def pitch_imbalance(self) -> float:
        """The pitch torque the trim balances, L1 V_d trim [N m]."""
        return self.l1 * self.v_d_trim

    @property
    def e_min(self) -> float:
        """Lowest elevation: the arm resting on the table [rad]."""
        return -self.e_off

    @property
    def e_max(self) -> float:
        """Highest elevation the mechanics allow [rad]."""
        return -self.e_off + self.elevation_span

    def derived(self) -> dict[str, float]:
        """All derived constants by name, for printing and JSON."""
        names = ("k_f", "j_p", "j_e", "j_lam", "l1", "l2", "l3", "l4", "k1", "k2", "k3")
        return {n: getattr(self, n) for n in names}


def _section(data: dict, name: str) -> dict:
    sec = data.get(name, {})
    if not isinstance(sec, dict):
        raise RigFileError(f"[{name}] must be a table")
    return sec


def _hil_spec(sec: dict) -> HilSpec:
    """The ``[hil]`` table, each entry checked for its type (ranges: :class:`HilSpec`)."""
    known = {f for f in HilSpec.__dataclass_fields__}
    unknown = set(sec) - known
    if unknown:
        raise RigFileError(f"unknown [hil] entries: {sorted(unknown)}")
    kwargs: dict = {}
    for name in ("board_type", "board_id"):
        if name in sec:
            if not isinstance(sec[name], str):
                raise RigFileError(f"[hil] {name} must be a string, got {sec[name]!r}")
            kwargs[name] = sec[name]
    for name in ("encoder_channels", "analog_channels"):
        if name in sec:
            chans = sec[name]
            if not isinstance(chans, list) or not all(type(c) is int for c in chans):
                raise RigFileError(f"[hil] {name} must be a list of integers, got {chans!r}")
            kwargs[name] = tuple(chans)
    for name in ("amplifier_gain", "dac_limit", "watchdog_s"):
        if name in sec:
            if type(sec[name]) not in (int, float):
                raise RigFileError(f"[hil] {name} must be a number, got {sec[name]!r}")
            kwargs[name] = float(sec[name])
    return HilSpec(**kwargs)


def params_from_dict(data: dict) -> HeliParams:
    """Build :class:`HeliParams` from the parsed TOML of a rig file (missing keys keep defaults)."""
    known = {"name", "geometry", "mass", "calibration", "limits", "encoders", "hil"}
    unknown = set(data) - known
    if unknown:
        raise RigFileError(f"unknown rig file entries: {sorted(unknown)}")
    geo, mass, cal = _section(data, "geometry"), _section(data, "mass"), _section(data, "calibration")
    lim, enc = _section(data, "limits"), _section(data, "encoders")
    base = HeliParams()
    try:
        kwargs = dict(
            name=str(data.get("name", base.name)),
            l_c=float(geo.get("l_c", base.l_c)),
            l_h=float(geo.get("l_h", base.l_h)),
            l_p=float(geo.get("l_p", base.l_p)),
            m_p=float(mass.get("m_p", base.m_p)),
            m_c=float(mass.get("m_c", base.m_c)),
            g=float(cal.get("g", base.g)),
            v_s_star=float(cal.get("v_s_star", base.v_s_star)),
            e_off=math.radians(float(cal.get("e_off_deg", math.degrees(base.e_off)))),
            p_off=math.radians(float(cal.get("p_off_deg", 0.0))),
            v_d_trim=float(cal.get("v_d_trim", 0.0)),
            v_max=float(lim.get("v_max", base.v_max)),
            pitch_limit=math.radians(float(lim.get("pitch_deg", math.degrees(base.pitch_limit)))),
            elevation_span=math.radians(
                float(lim.get("elevation_span_deg", math.degrees(base.elevation_span)))),
            travel_rate=float(lim.get("travel_rate", base.travel_rate)),
            encoders=EncoderSpec(**{k: int(v) for k, v in enc.items()}),
            hil=_hil_spec(_section(data, "hil")),
        )
    except (TypeError, ValueError) as exc:
        if isinstance(exc, RigFileError):
            raise
        raise RigFileError(f"bad rig file value: {exc}") from exc
    return HeliParams(**kwargs)


def rig_path(name_or_path: str | Path | None = None) -> Path:
    """The file of a rig given by bundled name (``"default"``) or by TOML file path."""
    if name_or_path is None:
        name_or_path = "default"
    path = Path(name_or_path)
    if not path.suffix:
        path = RIGS_DIR / f"{name_or_path}.toml"
    return path


def load_rig(name_or_path: str | Path | None = None) -> HeliParams:
    """Load a rig by bundled name (``"default"``) or by TOML file path."""
    path = rig_path(name_or_path)
    if not path.is_file():
        raise RigFileError(f"rig file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"{path}: {exc}") from exc
    return params_from_dict(data)
