"""The Foxglove layout for a rig: the 3D panel, the lab's plots and the fault flags, set up.

Generated with the Foxglove SDK's layout types, never edited by hand::

    python -m backend.foxglove.layout [--rig NAME] > docs/foxglove-layout.json

Plots (series by the signal tables' names, so the indices follow the tables):

========  ==========================================================================
panel     series
========  ==========================================================================
pitch     measured y_p, estimate xhat_p, reference p_c
elevation measured y_e, estimate xhat_e, reference e_c
travel    measured λ̇ (the derivative of y_lam), estimate xhat_lamdot, reference lamdot_c
rate
motors    V_f, V_b as written
faults    the fault bits, armed, controller mode (state transitions)
========  ==========================================================================

Every series uses the log time, the timeline Foxglove plays by (the tick's time on the wall
clock, for telemetry).
"""

from __future__ import annotations

import argparse
import json
import re

import foxglove.layouts as fl

from backend.bus.keys import RigKeys
from backend.control.signals import REFERENCE
from backend.foxglove.rig import WORLD
from plant.signals import INPUT, OUTPUT, STATE


def _path(topic: str, field: str) -> str:
    """A message path on ``topic``: the topic bare when Foxglove's grammar allows it, else quoted."""
    if re.fullmatch(r"[a-zA-Z0-9_/-]+", topic):
        return f"{topic}.{field}"
    return '"' + topic.replace("\\", "\\\\").replace('"', '\\"') + f'".{field}'


def _series(topic: str, field: str, label: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=_path(topic, field), label=label, enabled=True, timestamp_method="receiveTime")


def _plot(title: str, series: list[fl.PlotSeries], unit: str) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series, show_legend=True, y_axis_label=unit,
                                                          time_window_mode="automatic"))


def _tracking(tel: str, label: str, measured: str, state: str, reference: str) -> fl.PlotPanel:
    unit = STATE[STATE.index(state)].unit
    return _plot(f"{label} [{unit}]", [
        _series(tel, measured, f"{label} measured"),
        _series(tel, f"xhat[{STATE.index(state)}]", f"{label} estimate"),
        _series(tel, f"r[{REFERENCE.index(reference)}]", f"{label} reference"),
    ], unit)


def layout(rig: str = "default") -> fl.Layout:
    """The layout for rig ``rig`` (its bus name)."""
    k = RigKeys(rig)
    tel = k.telemetry
    three_d = fl.ThreeDeePanel(title="rig", config=fl.ThreeDeeConfig(
        follow_tf=WORLD, fixed_frame=WORLD, follow_mode="follow-none",
        topics={k.key("scene"): fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    pitch = _tracking(tel, "p", f"y[{OUTPUT.index('p')}]", "p", "p_c")
    elevation = _tracking(tel, "e", f"y[{OUTPUT.index('e')}]", "e", "e_c")
    travel_rate = _tracking(tel, "λ̇", f"y[{OUTPUT.index('lam')}].@derivative", "lamdot", "lamdot_c")
    motors = _plot("motors [V]", [_series(tel, f"u[{INPUT.index(n)}]", n) for n in INPUT.names], "V")
    faults = fl.StateTransitionsPanel(title="faults", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=_path(tel, "flags"), label="fault bits", timestamp_method="receiveTime"),
        fl.StateTransitionsSeries(value=_path(tel, "armed"), label="armed", timestamp_method="receiveTime"),
        fl.StateTransitionsSeries(value=_path(tel, "mode"), label="mode", timestamp_method="receiveTime"),
    ]))
    plots = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in
                                                         (pitch, elevation, travel_rate, motors)]
                              + [fl.SplitItem(proportion=0.6, content=faults)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=three_d), fl.SplitItem(proportion=1, content=plots)]))


def layout_json(rig: str = "default") -> str:
    """The layout as the JSON Foxglove imports, indented, ending in a newline."""
    return json.dumps(json.loads(layout(rig).to_json()), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.foxglove.layout", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="default", help="the rig's bus name (default: default)")
    args = ap.parse_args(argv)
    print(layout_json(RigKeys(args.rig).rig), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
