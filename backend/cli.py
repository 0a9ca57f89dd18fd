"""The ``helilab`` command: one entry point, each subcommand wires its parts in ``backend.compose``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from backend.config import MODES, ConfigError
from backend.design import DesignError
from backend.bus.messages import MessageError
from backend.recording import RecordingError
from plant.params import RigFileError

OBSERVER_CHOICES = {"none": "derivative", "full": "full", "elev_travel": "elev_travel", "kalman": "kalman",
                    "custom": "custom"}


def _design_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="default", help="bundled rig name or rig TOML file")
    p.add_argument("--config", default=None, help="lab configuration TOML (default: the report's values)")


def _net_args(p: argparse.ArgumentParser, rig: bool = True) -> None:
    if rig:
        p.add_argument("--rig", default="default", help="rig name (bundled) or rig TOML file")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")


def cmd_design(args: argparse.Namespace) -> int:
    from backend.compose import load_design
    from backend.report import design_to_dict, format_design, report_comparison

    d = load_design(args.rig, args.config)
    if args.json:
        out = design_to_dict(d)
        out["report_comparison"] = report_comparison(d)
        print(json.dumps(out, indent=2))
    else:
        print(format_design(d))
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from backend.compose import run_scenario

    return run_scenario(args.rig, args.config, args.controller, OBSERVER_CHOICES[args.observer],
                        args.scenario, args.duration, args.out, args.seed, args.ideal)


def build_parser() -> argparse.ArgumentParser:
    from backend.scenarios import SCENARIOS

    ap = argparse.ArgumentParser(prog="helilab", description="Remote lab console for the 3-DOF helicopter")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("design", help="print every gain and pole of the lab's designs")
    _design_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("sim", help="fly a scripted scenario headless, faster than real time")
    _design_args(p)
    p.add_argument("--controller", choices=MODES, required=True)
    p.add_argument("--observer", choices=sorted(OBSERVER_CHOICES), default="none",
                   help="none = the lab's filtered derivative")
    p.add_argument("--scenario", choices=sorted(SCENARIOS), required=True)
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, help="CSV file at the loop rate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ideal", action="store_true", help="switch every simulator effect off")
    p.set_defaults(func=cmd_sim)

    from backend import cli_net

    cli_net.add_commands(sub, _net_args)
    from backend import cli_rec

    cli_rec.add_commands(sub, _net_args)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (DesignError, ConfigError, RigFileError, RecordingError, MessageError, OSError) as exc:
        print(f"helilab {args.command}: {exc}", file=sys.stderr)
        return 2

if __name__ == "__main__":   # pragma: no cover
    sys.exit(main())
