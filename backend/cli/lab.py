"""The lab's maths from the command line: ``helilab design`` and ``helilab sim``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from backend.cli.common import design_args
from backend.control.config import MODES

OBSERVER_CHOICES = {"none": "derivative", "full": "full", "elev_travel": "elev_travel", "kalman": "kalman",
                    "custom": "custom"}


def format_design(d) -> str:
    """Human-readable ``helilab design`` output."""
    from backend.bus.design_wire import design_to_dict, poles_wire
    from backend.control.report import report_comparison

    dd = design_to_dict(d)
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        fmt = lambda M: np.array2string(np.asarray(M) + 0.0, prefix="    ")  # noqa: E731
        cp = lambda p: ", ".join(f"{z[0]:.4g}{z[1]:+.4g}j" if z[1] else f"{z[0]:.4g}" for z in p)  # noqa: E731
        out = [f"rig {dd['rig']}  mode {dd['mode']}  estimator {dd['estimator']}  dt {d.dt * 1e3:.3g} ms",
               f"K1 = {d.params.k1:.4f}   K2 = {d.params.k2:.4f}   K3 = {d.params.k3:.4f}   "
               f"K_f = {d.params.k_f:.4f} N/V",
               f"PD poles: {cp(dd['pd']['poles'])}",
               f"LQR  K =\n    {fmt(d.lqr.K)}\n     P =\n    {fmt(d.lqr.P)}\n     poles: {cp(dd['lqr']['poles'])}",
               f"LQR+I K =\n    {fmt(d.lqr_i.K)}\n     P =\n    {fmt(d.lqr_i.P)}\n     poles: {cp(dd['lqr_i']['poles'])}"]
        for name, o in d.observers.items():
            out.append(f"observer {name} (y = {', '.join(o.outputs)}) L =\n    {fmt(o.L)}\n"
                       f"     poles: {cp(poles_wire(o.poles))}")
    out.append("compared with the report:")
    for row in report_comparison(d):
        mark = "same" if row["match"] else "DIFFERS"
        why = f"  ({row['why']})" if row["why"] else ""
        out.append(f"  {row['entry']:<12} report {row['report']:>9.4g}  helilab {row['helilab']:>9.4g}  {mark}{why}")
    return "\n".join(out)


def cmd_design(args: argparse.Namespace) -> int:
    from backend.bus.design_wire import design_to_dict
    from backend.control.designs import load_design
    from backend.control.report import report_comparison

    d = load_design(args.rig, args.config)
    if args.json:
        out = design_to_dict(d)
        out["report_comparison"] = report_comparison(d)
        print(json.dumps(out, indent=2))
    else:
        print(format_design(d))
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    """``helilab sim``: fly a scenario headless, write CSV, print step metrics."""
    from backend.control.designs import load_design
    from backend.sim.runs import run, scenario_metrics
    from backend.sim.scenarios import SCENARIOS
    from plant.sim.simulator import SimConfig

    mode, estimator, scenario = args.controller, OBSERVER_CHOICES[args.observer], args.scenario
    sc = SCENARIOS[scenario]
    if mode not in sc.modes:
        raise SystemExit(f"helilab sim: scenario {scenario!r} is for controllers {list(sc.modes)}, not {mode!r}")
    sim_config = SimConfig.ideal(seed=args.seed) if args.ideal else SimConfig(seed=args.seed)
    patch = {"mode": mode, "estimator": estimator, **{k: v for k, v in sc.overrides.items() if k == mode}}
    design = load_design(args.rig, args.config, patch, sim_config)
    t0 = time.perf_counter()
    log = run(design, sc, sim_config, args.duration)
    wall = time.perf_counter() - t0
    if args.out is not None:
        log.write_csv(args.out)
    simulated = len(log.t) * design.dt
    print(f"{scenario}: {mode} + {estimator}, {simulated:.1f} s simulated in {wall:.2f} s "
          f"({simulated / wall:.0f}x real time){f', wrote {args.out}' if args.out else ''}")
    for name, m in scenario_metrics(log, sc).items():
        settle = "not within the run" if m.settling_time != m.settling_time else f"{m.settling_time:.3f} s"
        print(f"  {name}: rise {m.rise_time:.3f} s, overshoot {m.overshoot:.1f} %, "
              f"settling (2 %) {settle}, steady-state error {m.steady_state_error:.4g}")
    return 0


SCENARIO_NAMES = ("elev_rate_step", "joystick_script", "pitch_step", "travel_rate_step")


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="print every gain and pole of the lab's designs")
    design_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("sim", help="fly a scripted scenario headless, faster than real time")
    design_args(p)
    p.add_argument("--controller", choices=MODES, required=True)
    p.add_argument("--observer", choices=sorted(OBSERVER_CHOICES), default="none",
                   help="none = the lab's filtered derivative")
    p.add_argument("--scenario", choices=SCENARIO_NAMES, required=True)
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, help="CSV file at the loop rate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ideal", action="store_true", help="switch every simulator effect off")
    p.set_defaults(func=cmd_sim)
