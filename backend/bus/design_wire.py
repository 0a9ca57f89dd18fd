"""A design as plain data, the wire format of the bus's configuration replies and ``helilab design --json``.

Complex poles are ``[re, im]`` pairs; matrices are lists of rows.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from backend.control.designs import LabDesign
from plant.model import PART3_STATES
from plant.signals import LINEAR_INPUT, OUTPUT, STATE

# row and column names of the matrices, for labelled tables
LQR_STATES = tuple(STATE[i].name for i in PART3_STATES)
NAMES = {"state": list(STATE.names), "outputs": list(OUTPUT.names), "inputs": list(LINEAR_INPUT.names),
         "lqr_states": list(LQR_STATES), "lqr_i_states": [*LQR_STATES, "gamma", "zeta"],
         "references": ["p_c", "edot_c"]}


def poles_wire(p: Any) -> list[list[float]]:
    return [[float(np.real(z)), float(np.imag(z))] for z in np.asarray(p).ravel()]


def matrix_wire(M: Any) -> list:
    return (np.asarray(M, dtype=float) + 0.0).tolist()   # + 0.0 turns -0.0 into 0.0


def design_to_dict(d: LabDesign) -> dict[str, Any]:
    """Everything ``helilab design --json`` prints and the bus's configuration replies carry."""
    prm, cfg = d.params, d.config
    obs_name = cfg.estimator if cfg.estimator in d.observers else "full"
    active = d.observers[obs_name]
    observers = {k: {"outputs": list(o.outputs), "L": matrix_wire(o.L), "poles": poles_wire(o.poles)}
                 for k, o in d.observers.items()}
    return {
        "rig": prm.name, "mode": cfg.mode, "estimator": cfg.estimator, "dt": d.dt,
        "K1": prm.k1, "K2": prm.k2, "K3": prm.k3,
        "params": prm.derived(),
        "rig_params": {k: v for k, v in dataclasses.asdict(prm).items()},
        "pd": {"kpp": cfg.pd.kpp, "kpd": cfg.pd.kpd, "krp": cfg.pd.krp, "poles": poles_wire(d.pd_poles)},
        "lqr": {"K": matrix_wire(d.lqr.K), "P": matrix_wire(d.lqr.P), "poles": poles_wire(d.lqr.poles)},
        "lqr_i": {"K": matrix_wire(d.lqr_i.K), "P": matrix_wire(d.lqr_i.P), "poles": poles_wire(d.lqr_i.poles)},
        "observer": {"name": obs_name, "L": matrix_wire(active.L), "poles": poles_wire(active.poles), **observers},
        "names": NAMES,
        "closed_loop": {"poles": poles_wire(d.closed_loop_poles(cfg.mode)),
                        "lqr": poles_wire(d.lqr.poles), "lqr_i": poles_wire(d.lqr_i.poles),
                        "pd": poles_wire(d.pd_poles)},
    }
