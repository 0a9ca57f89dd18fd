"""A design as plain data, the wire format of the bus's configuration replies and ``helilab design --json``.

Complex poles are ``[re, im]`` pairs; matrices are lists of rows.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from backend.control.designs import LAWS, LabDesign
from backend.control.modes import MODES
from plant.signals import LINEAR_INPUT, OUTPUT, STATE

# row and column names of the matrices, for labelled tables (a state-feedback mode's: <mode>_states)
NAMES = {"state": list(STATE.names), "outputs": list(OUTPUT.names), "inputs": list(LINEAR_INPUT.names),
         **{f"{m.name}_states": list(m.states) for m in MODES if m.states},
         "references": ["p_c", "edot_c"]}


def poles_wire(p: Any) -> list[list[float]]:
    return [[float(np.real(z)), float(np.imag(z))] for z in np.asarray(p).ravel()]


def matrix_wire(M: Any) -> list:
    return (np.asarray(M, dtype=float) + 0.0).tolist()   # + 0.0 turns -0.0 into 0.0


# a design entry on the wire, by the kind its mode's ``gains`` give it
WIRE = {"number": lambda v: v, "matrix": matrix_wire, "poles": poles_wire}


def design_to_dict(d: LabDesign) -> dict[str, Any]:
    """Everything ``helilab design --json`` prints and the bus's configuration replies carry."""
    prm, cfg = d.params, d.config
    obs_name = cfg.estimator if cfg.estimator in d.observers else "full"
    active = d.observers[obs_name]
    observers = {k: {"outputs": list(o.outputs), "L": matrix_wire(o.L), "poles": poles_wire(o.poles)}
                 for k, o in d.observers.items()}
    sections = mode_sections(d)
    return {
        "rig": prm.name, "mode": cfg.mode, "estimator": cfg.estimator, "dt": d.dt,
        "K1": prm.k1, "K2": prm.k2, "K3": prm.k3,
        "params": prm.derived(),
        "rig_params": {k: v for k, v in dataclasses.asdict(prm).items()},
        **sections,
        "observer": {"name": obs_name, "L": matrix_wire(active.L), "poles": poles_wire(active.poles), **observers},
        "names": NAMES,
        # each designed mode's by name (the wire's order since the first recordings)
        "closed_loop": {"poles": poles_wire(d.closed_loop_poles(cfg.mode)),
                        **{name: [list(z) for z in sections[name]["poles"]] for name in sorted(sections)}},
    }


def mode_sections(d: LabDesign) -> dict[str, dict[str, Any]]:
    """Each designed mode's section (``design.<mode>``): the entries its ``gains`` name, in table order."""
    out = {}
    for m in MODES:
        if m.designed:
            values = LAWS[m.name].gains(d)
            out[m.name] = {entry: WIRE[kind](values[entry]) for entry, kind in m.gains}
    return out
