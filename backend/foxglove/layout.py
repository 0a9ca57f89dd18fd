"""The Foxglove layout for a rig: the 3D panel, the lab's plots and the fault flags, set up.

Built with the Foxglove SDK's layout types and written in the exported-layout shape that
Foxglove's and Lichtblick's "Import layout" read (:func:`exported`), never edited by hand::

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
from typing import Any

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


# the SDK's panel types -> the panel type an exported layout names in its panel ids
PANEL_IDS = {"ThreeDee": "3D", "Plot": "Plot", "StateTransitions": "StateTransitions"}
# what Studio's own panels save beside the SDK's fields (time on the x axis, synced to the timeline)
PANEL_DEFAULTS: dict[str, dict[str, Any]] = {"Plot": {"xAxisVal": "timestamp", "isSynced": True},
                                             "StateTransitions": {"isSynced": True}}
PLAYBACK_CONFIG = {"speed": 1.0}


def _mosaic(node: dict[str, Any], config_by_id: dict[str, Any]) -> str | dict[str, Any]:
    """The SDK's layout tree as a mosaic tree: a panel id, or a split of two with the first's percentage.

    A split of n items is the first item against a split of the other n - 1; each panel's
    config goes to ``config_by_id`` under ``<type>!helilab<n>``, its title as ``foxglovePanelTitle``.
    """
    if node["type"] == "panel":
        kind = PANEL_IDS[node["panelType"]]
        pid = f"{kind}!helilab{len(config_by_id) + 1}"
        config_by_id[pid] = {**PANEL_DEFAULTS.get(kind, {}), **node.get("config", {}), **({"foxglovePanelTitle": node["title"]}
                                                          if node.get("title") else {})}
        return pid
    items = node["items"]
    if len(items) == 1:
        return _mosaic(items[0]["content"], config_by_id)
    first = _mosaic(items[0]["content"], config_by_id)
    rest = {"type": "split", "direction": node["direction"], "items": items[1:]}
    share = float(items[0].get("proportion", 1)) / sum(float(i.get("proportion", 1)) for i in items)
    return {"first": first, "second": _mosaic(rest, config_by_id), "direction": node["direction"],
            "splitPercentage": round(100 * share, 3)}


def exported(rig: str = "default") -> dict[str, Any]:
    """The layout in the shape Foxglove's and Lichtblick's "Import layout" read (an exported layout):
    ``configById``, ``layout`` (the mosaic tree), ``globalVariables``, ``userNodes``, ``playbackConfig``."""
    config_by_id: dict[str, Any] = {}
    tree = _mosaic(json.loads(layout(rig).to_json())["content"], config_by_id)
    return {"configById": config_by_id, "globalVariables": {}, "userNodes": {},
            "playbackConfig": dict(PLAYBACK_CONFIG), "layout": tree}


def layout_json(rig: str = "default") -> str:
    """The exported layout as the JSON file Foxglove imports, indented, ending in a newline."""
    return json.dumps(exported(rig), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.foxglove.layout", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="default", help="the rig's bus name (default: default)")
    args = ap.parse_args(argv)
    print(layout_json(RigKeys(args.rig).rig), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
