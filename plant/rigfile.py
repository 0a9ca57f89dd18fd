"""Writing a rig file's calibration, and the simulator's truth for a rig whose file is off.

:func:`write_calibration` changes entries of the ``[calibration]`` table in place (the rest of
the file, its comments included, is kept line for line), adds a comment saying who calibrated
and when, checks that the new text loads as a rig with exactly the values asked for, keeps the
previous file as a dated backup beside it (``<stem>.YYYYmmdd-HHMMSS.toml.bak``, never
overwriting one) and replaces the file atomically (a temporary file in the same folder, fsync,
``os.replace``): a crash leaves the old file or the new one, never half of either.

:func:`load_sim_truth` reads a rig file that the *simulator* flies while the backend designs
from another (``helilab backend --sim-truth FILE``): a rig whose calibration is off. Besides
the rig's own tables it may hold a ``[sim]`` table:

==============  =======  ==========================================  ===================
entry           unit     meaning                                     range
==============  =======  ==========================================  ===================
pitch_bias      N m      the true pitch imbalance (nose heavy +)     [-0.05, 0.05]
noise_std       rad      measurement noise on p, e, lam              3 entries, [0, 0.05]
==============  =======  ==========================================  ===================
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import tomllib
from datetime import datetime, timezone
from pathlib import Path

from plant.params import HeliParams, RigFileError, params_from_dict

# entry of [calibration] -> (unit, lo, hi): what a calibration may write
CALIBRATION_ENTRIES: dict[str, tuple[str, float, float]] = {
    "v_s_star": ("V", 1.0, 10.0),
    "v_d_trim": ("V", -5.0, 5.0),
}
WHO = re.compile(r"[A-Za-z0-9 _.@:+\-]{1,64}")
MAX_RIG_FILE_BYTES = 65536
SIM_ENTRIES = {"pitch_bias": (-0.05, 0.05), "noise_std": (0.0, 0.05)}


def check_who(who: str) -> str:
    """Who calibrated, as written into the file's comment: 1-64 plain characters (no newline)."""
    if not isinstance(who, str) or not WHO.fullmatch(who):
        raise RigFileError(f"who must be 1-64 of letters, digits, space and _ . @ : + -, got {str(who)[:80]!r}")
    return who


def check_values(values: dict[str, float]) -> dict[str, float]:
    """The calibration entries to write, each known, a finite number and in its range."""
    if not isinstance(values, dict) or not values:
        raise RigFileError("nothing to write: give at least one calibration entry")
    out = {}
    for name, value in values.items():
        if name not in CALIBRATION_ENTRIES:
            raise RigFileError(f"[calibration] {name!r} is not an entry a calibration writes "
                               f"({', '.join(CALIBRATION_ENTRIES)})")
        unit, lo, hi = CALIBRATION_ENTRIES[name]
        if type(value) not in (int, float) or not math.isfinite(value) or not lo <= value <= hi:
            raise RigFileError(f"[calibration] {name} must be a finite number in [{lo:g}, {hi:g}] {unit}, "
                               f"got {value!r}")
        out[name] = float(value)
    return out


def _edited(text: str, values: dict[str, float], comment: str) -> str:
    """``text`` with each entry of ``values`` set in its ``[calibration]`` table (added if missing)."""
    lines = text.splitlines()
    header = re.compile(r"^\s*\[\s*calibration\s*\]\s*(#.*)?$")
    start = next((i for i, ln in enumerate(lines) if header.match(ln)), None)
    if start is None:
        lines += ["", "[calibration]"]
        start = len(lines) - 1
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"^\s*\[", lines[i])), len(lines))
    todo = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"^(\s*)([A-Za-z_][A-Za-z0-9_]*)(\s*=\s*)([^#]*?)(\s*#.*)?$", lines[i])
        if m and m.group(2) in todo:
            lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}{todo.pop(m.group(2))!r}{m.group(5) or ''}"
    insert = [f"{name} = {value!r}" for name, value in todo.items()]
    lines[start + 1:start + 1] = [comment, *insert]
    return "\n".join(lines) + "\n"


def backup_name(path: Path, when: datetime) -> Path:
    """A backup path beside ``path`` for ``when`` that does not exist yet."""
    stamp = when.astimezone(timezone.utc).strftime("%Y%m%d-%H%M%S")
    for n in range(1000):
        cand = path.with_name(f"{path.stem}.{stamp}{'' if n == 0 else f'-{n}'}{path.suffix}.bak")
        if not cand.exists():
            return cand
    raise RigFileError(f"no free backup name for {path.name} at {stamp}")


def write_calibration(path: str | Path, values: dict[str, float], who: str,
                      when: datetime | None = None) -> tuple[HeliParams, Path]:
    """Write ``values`` into the rig file ``path``'s ``[calibration]``; return the new rig and the backup.

    Parameters
    ----------
    path : the rig file (it must exist and load)
    values : entries of :data:`CALIBRATION_ENTRIES` -> value (V)
    who : who calibrated (:func:`check_who`), written in the comment with ``when`` (UTC)
    when : the time of the calibration; default now

    Raises :class:`RigFileError` (nothing written) for a bad entry, a file that does not load
    before or after, or one that cannot be written.
    """
    path = Path(path)
    values, who = check_values(values), check_who(who)
    when = when or datetime.now(timezone.utc)
    try:
        if path.stat().st_size > MAX_RIG_FILE_BYTES:
            raise RigFileError(f"{path.name} is larger than {MAX_RIG_FILE_BYTES} bytes: not a rig file")
        old_text = path.read_text()
        old = params_from_dict(tomllib.loads(old_text))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RigFileError(f"cannot read the rig file {path.name}: {exc}") from None
    stamp = when.astimezone(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    said = ", ".join(f"{k} {getattr(old, k):.4g} -> {v:.4g}" for k, v in values.items())
    new_text = _edited(old_text, values, f"# calibrated by {who} at {stamp}: {said}")
    try:
        new = params_from_dict(tomllib.loads(new_text))
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"the calibrated rig file would not parse ({exc}): nothing written") from None
    wrong = [k for k, v in values.items() if getattr(new, k) != v]
    if wrong:
        raise RigFileError(f"the calibrated rig file would not hold {wrong}: nothing written")
    backup = backup_name(path, when)
    tmp = None
    try:
        shutil.copy2(path, backup)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            f.write(new_text)
            f.flush()
            os.fsync(f.fileno())
        shutil.copymode(path, tmp)
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise RigFileError(f"cannot write the rig file {path.name}: {exc}") from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return new, backup


def load_sim_truth(path: str | Path) -> tuple[HeliParams, dict[str, object]]:
    """The rig the simulator flies (a rig file) and its ``[sim]`` entries as SimConfig overrides."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RigFileError(f"cannot read the simulator's rig file {path}: {exc}") from None
    sim = data.pop("sim", {})
    if not isinstance(sim, dict) or set(sim) - set(SIM_ENTRIES):
        raise RigFileError(f"[sim] may hold only {sorted(SIM_ENTRIES)}, got {sim!r}"[:200])
    out: dict[str, object] = {}
    if "pitch_bias" in sim:
        v = sim["pitch_bias"]
        lo, hi = SIM_ENTRIES["pitch_bias"]
        if type(v) not in (int, float) or not (math.isfinite(v) and lo <= v <= hi):
            raise RigFileError(f"[sim] pitch_bias must be a number in [{lo}, {hi}] N m, got {v!r}")
        out["pitch_bias"] = float(v)
    if "noise_std" in sim:
        v = sim["noise_std"]
        lo, hi = SIM_ENTRIES["noise_std"]
        if not (isinstance(v, list) and len(v) == 3 and all(type(s) in (int, float) and math.isfinite(s)
                                                            and lo <= s <= hi for s in v)):
            raise RigFileError(f"[sim] noise_std must be 3 numbers in [{lo}, {hi}] rad, got {v!r}")
        out["noise_std"] = tuple(float(s) for s in v)
    return params_from_dict(data), out
