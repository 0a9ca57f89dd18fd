"""Lab configuration: controller mode, estimator, every gain and weight, as frozen dataclasses.

Loaded from TOML (``backend/lab.toml`` holds the report's values) and patched live by the
console with nested dicts such as ``{"lqr": {"q": [20, 10, 50]}, "mode": "lqr"}``. A patch is
checked entry by entry; a wrong key or type raises :class:`ConfigError` naming the entry.

Modes: the table of :mod:`backend.control.modes` (``feedforward``, ``pd``, ``lqr``, ``lqr_i``, ...).
Estimators: ``derivative`` (the lab's 50 s/(s + 50)), ``full`` (observer, y = [p, e, lam]),
``elev_travel`` (observer, y = [e, lam]), ``kalman`` (steady-state Kalman, y = [p, e, lam]),
``custom`` (observer on ``observer.custom_outputs``, e.g. ["p", "e"] to see Part 4 P3's rank 4).

Every number is checked when a configuration is built (a file, a live patch): NaN or infinity
raises :class:`ConfigError` with code ``non_finite``, a value outside its range code ``config``;
weights and poles are checked by the design (shape, definiteness, conjugates).

=============================  ===========  ====================
entry                          unit         range
=============================  ===========  ====================
rate_hz                        Hz           [50, 2000]
joystick.dead_zone             1            [0, 1)
joystick.pitch_max             rad          [0, 0.6]
joystick.edot_max              rad/s        [0, 1]
joystick.travel_rate_max       rad/s        [0, 2]
joystick.elevation_max         rad          [0, 1.2]
feedforward.k_x, k_y           V            [-10, 10]
pd.kpp, pd.kep                 V/rad        [-1000, 1000]
pd.kpd, pd.ked                 V s/rad      [-1000, 1000]
pd.kei                         V/(rad s)    [-1000, 1000]
pd.krp                         rad/(rad/s)  [-100, 100]
pd.pitch_ref_limit             rad          [0, 0.6]
observer.scale                 1            (0, 1000]
observer.spacing               1            [0, 10]
observer.slow_elev_travel      1            each (0, 1], at most 6
observer.poles_*               rad/s        at most 6, each a number or [re, im]
kalman.process_std             rad/s^2      3 entries, each (0, 1000]
kalman.measurement_std         rad          0 or 3 entries, each (0, 1]
lqr.q, .r, lqr_i.q, .r         1            at most 6 x 6 numbers
=============================  ===========  ====================
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.control import modes as _modes
from backend.errors import LabError

MODES = _modes.NAMES
ESTIMATORS = ("derivative", "full", "elev_travel", "kalman", "custom")
DEFAULT_CONFIG = Path(__file__).parent / "lab.toml"

Weights = tuple  # diagonal (floats) or full matrix (tuple of rows)


class ConfigError(LabError, ValueError):
    """A configuration entry is unknown, of the wrong type or out of range; ``field`` names it.

    ``code`` is ``config``, or ``non_finite`` for NaN or infinity; ``str()`` is ``field: message``.
    """

    code = "config"

    def __init__(self, field: str, message: str, code: str = "config") -> None:
        super().__init__(message, field, code, shown=f"{field}: {message}")
        self.reason = message


# entry -> (unit, lo, hi, lo excluded, hi excluded); the table in the module docstring
RANGES: dict[str, tuple[str, float, float, bool, bool]] = {
    "rate_hz": ("Hz", 50.0, 2000.0, False, False),
    "joystick.dead_zone": ("1", 0.0, 1.0, False, True),
    "joystick.pitch_max": ("rad", 0.0, 0.6, False, False),
    "joystick.edot_max": ("rad/s", 0.0, 1.0, False, False),
    "joystick.travel_rate_max": ("rad/s", 0.0, 2.0, False, False),
    "joystick.elevation_max": ("rad", 0.0, 1.2, False, False),
    "feedforward.k_x": ("V", -10.0, 10.0, False, False),
    "feedforward.k_y": ("V", -10.0, 10.0, False, False),
    "pd.kpp": ("V/rad", -1e3, 1e3, False, False),
    "pd.kpd": ("V s/rad", -1e3, 1e3, False, False),
    "pd.krp": ("rad/(rad/s)", -100.0, 100.0, False, False),
    "pd.pitch_ref_limit": ("rad", 0.0, 0.6, False, False),
    "pd.kep": ("V/rad", -1e3, 1e3, False, False),
    "pd.kei": ("V/(rad s)", -1e3, 1e3, False, False),
    "pd.ked": ("V s/rad", -1e3, 1e3, False, False),
    "observer.scale": ("1", 0.0, 1e3, True, False),
    "observer.spacing": ("1", 0.0, 10.0, False, False),
    "observer.slow_elev_travel": ("1", 0.0, 1.0, True, False),
    "kalman.process_std": ("rad/s^2", 0.0, 1e3, True, False),
    "kalman.measurement_std": ("rad", 0.0, 1.0, True, False),
}
MAX_ENTRIES = 6              # of any list: poles, factors, a weight's rows
POLE_LISTS = ("poles_full", "poles_elev_travel", "poles_custom")


def check_range(name: str, value: float) -> None:
    """Raise :class:`ConfigError` unless ``value`` is finite and within ``RANGES[name]``."""
    unit, lo, hi, lo_open, hi_open = RANGES[name]
    if not math.isfinite(value):
        raise ConfigError(name, f"must be a finite number [{unit}], got {value}", "non_finite")
    if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
        span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ConfigError(name, f"{value:g} {unit} is outside {span}")


def complex_poles(given: tuple) -> list[complex]:
    """Poles as configured (each a number or ``[re, im]``) -> complex numbers [rad/s]."""
    return [complex(p[0], p[1]) if isinstance(p, tuple) else complex(p) for p in given]


def _check_poles(name: str, poles: tuple) -> None:
    if len(poles) > MAX_ENTRIES:
        raise ConfigError(name, f"at most {MAX_ENTRIES} poles, got {len(poles)}")
    for p in poles:
        if isinstance(p, tuple) and (len(p) != 2 or any(isinstance(v, tuple) for v in p)):
            raise ConfigError(name, f"a pole is a number or [re, im], got {list(p)}")


def _check_weight(name: str, w: tuple) -> None:
    if len(w) > MAX_ENTRIES or any(isinstance(row, tuple) and (len(row) > MAX_ENTRIES or
                                   any(isinstance(v, tuple) for v in row)) for row in w):
        raise ConfigError(name, f"expected at most {MAX_ENTRIES} diagonal entries or a square matrix of numbers")


@dataclass(frozen=True)
class JoystickConfig:
    """How the joystick axes (gamepad convention: x right +, y down +, each in [-1, 1]) map to references."""

    dead_zone: float = 0.1         # fraction of full deflection
    pitch_max: float = 0.5         # rad: lqr modes, x -> p_c
    edot_max: float = 0.4          # rad/s: lqr modes, -y -> edot_c
    travel_rate_max: float = 0.8   # rad/s: pd mode, x -> lamdot_c
    elevation_max: float = 0.35    # rad: pd mode, -y -> e_c


@dataclass(frozen=True)
class FeedforwardConfig:
    """Part 1 P3: V_d = k_x * x, V_s = V_s* + k_y * y (the report: 1 and -3)."""

    k_x: float = 1.0
    k_y: float = -3.0


@dataclass(frozen=True)
class PDConfig:
    """Part 2: PD pitch (20), P travel rate (32), elevation PID or joystick feed-forward."""

    kpp: float = 4.0
    kpd: float = 3.9751
    krp: float = -1.2
    travel_loop: bool = True
    pitch_ref_limit: float = 0.5   # rad, |p_c| from the travel loop
    elevation: str = "pid"         # "pid" on the measured elevation, or "joystick"
    kep: float = 30.0              # V/rad
    kei: float = 10.0              # V/(rad s)
    ked: float = 30.0              # V s/rad


@dataclass(frozen=True)
class LQRConfig:
    """Weights of an LQR design: diagonal entries or full matrices."""

    q: Weights = (20.0, 10.0, 50.0)
    r: Weights = (0.1, 1.0)


@dataclass(frozen=True)
class ObserverConfig:
    """Observer poles: Appendix C rule from the ``based_on`` design's fastest pole, or given."""

    based_on: str = "lqr_i"
    scale: float = 20.0
    spacing: float = 0.15
    slow_elev_travel: tuple[float, ...] = (0.25, 0.0001)
    poles_full: tuple[float, ...] = ()         # empty: by the rule
    poles_elev_travel: tuple[float, ...] = ()
    custom_outputs: tuple[str, ...] = ("p", "e", "lam")
    poles_custom: tuple[float, ...] = ()


@dataclass(frozen=True)
class KalmanConfig:
    """Steady-state Kalman filter: process noise on the accelerations, measurement noise."""

    process_std: tuple[float, float, float] = (1.0, 0.5, 0.2)      # rad/s^2 /sqrt(Hz) on pddot, eddot, lamddot
    measurement_std: tuple[float, ...] = ()   # rad on [p, e, lam]; empty: the simulator's noise model


@dataclass(frozen=True)
class LabConfig:
    """Everything the backend designs and flies from."""

    mode: str = _modes.DEFAULT
    estimator: str = "derivative"
    rate_hz: float = 500.0
    joystick: JoystickConfig = field(default_factory=JoystickConfig)
    feedforward: FeedforwardConfig = field(default_factory=FeedforwardConfig)
    pd: PDConfig = field(default_factory=PDConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)
    lqr_i: LQRConfig = field(default_factory=lambda: LQRConfig((10.0, 10.0, 100.0, 10.0, 100.0), (0.1, 3.0)))
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", f"unknown controller mode {self.mode!r}; choose from {list(MODES)}")
        if self.estimator not in ESTIMATORS:
            raise ConfigError("estimator", f"unknown estimator {self.estimator!r}; choose from {list(ESTIMATORS)}")
        if not (math.isfinite(self.rate_hz) and 50.0 <= self.rate_hz <= 2000.0):
            raise ConfigError("rate_hz", f"loop rate must be within 50..2000 Hz, got {self.rate_hz}")
        if self.pd.elevation not in ("pid", "joystick"):
            raise ConfigError("pd.elevation", "must be 'pid' or 'joystick'")
        bases = [m.name for m in _modes.MODES if m.states]      # the state-feedback designs
        if self.observer.based_on not in bases:
            raise ConfigError("observer.based_on", "must be " + " or ".join(map(repr, bases)))
        self._check_numbers()

    def _check_numbers(self) -> None:
        """Every scalar and list entry against :data:`RANGES`, lists against their shapes."""
        for name in RANGES:
            section, _, entry = name.rpartition(".")
            value = getattr(getattr(self, section) if section else self, entry)
            if isinstance(value, tuple):
                if len(value) > MAX_ENTRIES:
                    raise ConfigError(name, f"at most {MAX_ENTRIES} entries, got {len(value)}")
                for v in value:
                    if isinstance(v, tuple):
                        raise ConfigError(name, f"expected numbers, got {list(v)}")
                    check_range(name, v)
            else:
                check_range(name, value)
        if len(self.kalman.process_std) != 3:
            raise ConfigError("kalman.process_std", "needs 3 entries (pddot, eddot, lamddot)")
        if len(self.kalman.measurement_std) not in (0, 3):
            raise ConfigError("kalman.measurement_std", "needs 0 or 3 entries (p, e, lam)")
        for pole_list in POLE_LISTS:
            _check_poles(f"observer.{pole_list}", getattr(self.observer, pole_list))
        for section in (f.name for f in dataclasses.fields(self) if isinstance(getattr(self, f.name), LQRConfig)):
            for w in ("q", "r"):
                _check_weight(f"{section}.{w}", getattr(getattr(self, section), w))
        if len(self.observer.custom_outputs) > 3:
            raise ConfigError("observer.custom_outputs", "at most 3 of p, e, lam")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def updated(self, patch: dict[str, Any]) -> "LabConfig":
        """A new configuration with a nested patch applied; raises :class:`ConfigError`."""
        return _build(LabConfig, patch, "", base=self)


def _coerce(value: Any, tp: Any, name: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(name, f"expected true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(name, f"expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(name, f"expected a string, got {value!r}")
        return value
    if tp is tuple or origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(name, f"expected a list, got {value!r}")
        if typing.get_args(tp)[:1] == (str,):
            return tuple(_coerce(v, str, name) for v in value)
        out = []
        for v in value:
            if isinstance(v, (list, tuple)):
                out.append(_coerce(v, tuple, name))
            else:
                out.append(_coerce(v, float, name))
        return tuple(out)
    raise ConfigError(name, f"unsupported type {tp}")


def _build(cls: type, data: dict[str, Any], prefix: str, base: Any = None) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(prefix or "config", f"expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - fields
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"{where}{sorted(unknown)[0]}", f"unknown entry; known: {sorted(fields)}")
    base = base if base is not None else cls()
    kwargs = {}
    for name, value in data.items():
        tp, full = hints[name], f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, value, full, getattr(base, name))
        else:
            kwargs[name] = _coerce(value, tp if tp is not Weights else tuple, full)
    return dataclasses.replace(base, **kwargs)


def load_config(path: str | Path | None = None) -> LabConfig:
    """Read a lab configuration TOML (default: the report's values)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    if not path.is_file():
        raise ConfigError("config", f"file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"{path}: {exc}") from exc
    return _build(LabConfig, data, "")
