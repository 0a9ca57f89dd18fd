"""``helilab identify RECORDING.mcap``: the model checked against a recorded flight.

Prints each fitted parameter with its 95 % interval beside the rig file's value and Table 1's,
a star where that value lies outside the interval; ``--json`` prints the same for programs and
``--plot OUT.png`` draws measured against model-predicted p, e and lamdot (matplotlib, Agg).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

BUNDLED_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
HORIZON_S = 1.0     # s each predicted window flies from the measured state


class IdentifyArgsError(ValueError):
    user_facing = True


def _rig(args: argparse.Namespace, recorded: str):
    from plant.params import RIGS_DIR, load_rig

    if args.rig:
        return load_rig(args.rig), args.rig
    name = recorded if BUNDLED_NAME.fullmatch(recorded) and (RIGS_DIR / f"{recorded}.toml").is_file() else "default"
    return load_rig(name), name


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _differs(low: float, high: float, ref: float) -> bool | None:
    if not (math.isfinite(low) and math.isfinite(high)):
        return None
    return not (low <= ref <= high)


def summary(path: Path, rig_name: str, ident: Any, fitted: Any, nominal: Any) -> dict[str, Any]:
    """The result as JSON-ready data (NaN as null)."""
    return {
        "file": str(path), "rig": rig_name, "dt": ident.dt, "flying_s": round(ident.flying_s, 3),
        "segments": len(ident.segments), "blocks": ident.blocks, "level": 0.95,
        "residual_rms": dict(zip(("p", "e", "lam"), ident.residual_rms)),
        "parameters": [{"name": e.name, "label": e.label, "unit": e.unit, "estimate": _num(e.value),
                        "stderr": _num(e.stderr), "low": _num(e.low), "high": _num(e.high),
                        "rig_file": e.rig_file, "table1": e.table1,
                        "differs_rig_file": _differs(e.low, e.high, e.rig_file),
                        "differs_table1": _differs(e.low, e.high, e.table1)} for e in ident.estimates],
        "prediction_rms": {"horizon_s": HORIZON_S,
                           "fitted": {k: _num(v) for k, v in zip(("p", "e", "lamdot"), fitted.rms)},
                           "rig_file": {k: _num(v) for k, v in zip(("p", "e", "lamdot"), nominal.rms)}},
    }


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "—"
    return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3e}"


def print_text(s: dict[str, Any]) -> None:
    print(f"helilab identify: {s['file']}")
    print(f"  {s['flying_s']:.1f} s of flight in {s['segments']} segment{'s' if s['segments'] != 1 else ''} "
          f"({s['blocks']} blocks), "
          f"loop {1 / s['dt']:.0f} Hz; rig file {s['rig']}")
    head = f"  {'parameter':<42} {'estimate':>10}  {'95 % interval':<24} {'rig file':>11} {'Table 1':>11}"
    print(head)
    for p in s["parameters"]:
        name = f"{p['label']} [{p['unit']}]"
        est = p["estimate"] if p["estimate"] is not None else math.nan
        lo = p["low"] if p["low"] is not None else math.nan
        hi = p["high"] if p["high"] is not None else math.nan
        interval = f"[{_fmt(lo)}, {_fmt(hi)}]" if math.isfinite(lo) else "not seen (at 0)"
        rig = _fmt(p["rig_file"]) + (" *" if p["differs_rig_file"] else "  ")
        t1 = _fmt(p["table1"]) + (" *" if p["differs_table1"] else "  ")
        print(f"  {name:<42} {_fmt(est):>10}  {interval:<24} {rig:>11} {t1:>11}")
    print("  * outside the 95 % interval: the flight says otherwise (the lab's model has no friction,")
    print("    imbalance or motor lag, so a star there means the rig has it)")
    f, n = s["prediction_rms"]["fitted"], s["prediction_rms"]["rig_file"]
    print(f"  {s['prediction_rms']['horizon_s']:.0f} s predictions from the measured state, RMS error, fitted / rig file: "
          f"p {_fmt(f['p'])} / {_fmt(n['p'])} rad, e {_fmt(f['e'])} / {_fmt(n['e'])} rad, "
          f"λ̇ {_fmt(f['lamdot'])} / {_fmt(n['lamdot'])} rad/s")


def plot(out: Path, fitted: Any, nominal: Any) -> None:
    """Measured, fitted-model and rig-file-model p, e and lamdot over time, written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    for i, (ax, label) in enumerate(zip(axes, ("p [rad]", "e [rad]", "λ̇ [rad/s]"))):
        ax.plot(fitted.t, fitted.measured[:, i], color="black", lw=1.0, label="measured")
        ax.plot(fitted.t, fitted.predicted[:, i], color="tab:blue", lw=1.0, label="fitted model")
        ax.plot(nominal.t, nominal.predicted[:, i], color="tab:orange", lw=1.0, ls="--", label="rig file's model")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[0].set_title(f"each window flown {HORIZON_S:g} s from the measured state with the recorded volts")
    axes[-1].set_xlabel("loop time [s]")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=".identify-", suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=110)
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def _check(args: argparse.Namespace) -> None:
    if args.plot is not None:
        if args.plot.suffix.lower() != ".png":
            raise IdentifyArgsError(f"--plot must name a .png file, got {args.plot}")
        if args.plot.resolve() == args.file.resolve():
            raise IdentifyArgsError("--plot must not be the recording itself")
        if not args.plot.parent.is_dir():
            raise IdentifyArgsError(f"--plot: no folder {args.plot.parent}")
    for name in ("t_from", "t_to"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise IdentifyArgsError(f"--{name[2:]} must be a non-negative number of seconds, got {v}")
    if args.t_from is not None and args.t_to is not None and args.t_to <= args.t_from:
        raise IdentifyArgsError("--to must come after --from")


def cmd_identify(args: argparse.Namespace) -> int:
    from backend.recording.flight import read_flight
    from backend.recording.identify import identify
    from backend.recording.prediction import predict
    from backend.recording.reader import check_recording
    from plant.model import Coefficients

    _check(args)
    check_recording(args.file)
    flight = read_flight(args.file, args.t_from, args.t_to)
    rig, rig_name = _rig(args, flight.rig)
    ident = identify(flight, rig)
    fitted = predict(flight, ident.segments, ident.coefficients, ident.tau, HORIZON_S, rig.v_max)
    nominal = predict(flight, ident.segments, Coefficients.from_params(rig), 0.0, HORIZON_S, rig.v_max)
    s = summary(args.file, rig_name, ident, fitted, nominal)
    if args.plot is not None:
        plot(args.plot, fitted, nominal)
        s["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print_text(s)
        if args.plot is not None:
            print(f"  plot: {args.plot}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="fit K1-K3, imbalance, friction and motor lag to a recorded flight")
    p.add_argument("file", type=Path, help="a recording (.mcap) of a flight")
    p.add_argument("--rig", default=None,
                   help="rig name (bundled) or rig TOML file (default: the recording's rig if bundled, else default)")
    p.add_argument("--plot", type=Path, default=None, metavar="OUT.png",
                   help="draw measured against model-predicted p, e and travel rate")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--from", dest="t_from", type=float, default=None, metavar="S", help="seconds from the first tick")
    p.add_argument("--to", dest="t_to", type=float, default=None, metavar="S", help="seconds from the first tick")
    p.set_defaults(func=cmd_identify)
