"""A design as plain data (JSON, bus replies) and its comparison with the report's printed numbers.

Complex poles are ``[re, im]`` pairs; matrices are lists of rows.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from backend.lab_design import LabDesign

# (key, row, col or None, printed value, why a difference is expected when there is one)
_K1_NOTE = ("depends on K1; Table 1 gives K1 = l_p K_f / J_p = {k1:.4f}, and the printed "
            "entry implies a much smaller K1")
REPORT_ENTRIES: tuple[tuple[str, int | None, int | None, float, str], ...] = (
    ("k_f", None, None, 0.145, "eq. (19)"),
    ("k3", None, None, -0.0889, "the report prints L4/J_lam, dropping the factor V_s*"),
    ("lqr.K", 0, 2, 23.36, "eq. (45) prints 23,36 where eq. (43) gives P = 22.36: a typo"),
    ("lqr.K", 1, 0, 4.47, ""),
    ("lqr.K", 1, 1, 15.19, _K1_NOTE),
    ("lqr.P", 0, 1, 22.36, ""),
    ("lqr.P", 1, 0, 4.47, ""),
    ("lqr_i.K", 0, 2, 41.01, ""),
    ("lqr_i.K", 0, 4, 31.62, ""),
    ("lqr_i.K", 1, 0, 8.97, _K1_NOTE),
    ("lqr_i.K", 1, 1, 21.13, _K1_NOTE),
    ("lqr_i.K", 1, 3, 1.83, ""),
    ("lqr_i.P", 0, 1, 41.01, ""),
    ("lqr_i.P", 1, 0, 8.97, _K1_NOTE),
)


def _poles(p: Any) -> list[list[float]]:
    return [[float(np.real(z)), float(np.imag(z))] for z in np.asarray(p).ravel()]


def _mat(M: Any) -> list:
    return (np.asarray(M, dtype=float) + 0.0).tolist()   # + 0.0 turns -0.0 into 0.0


def design_to_dict(d: LabDesign) -> dict[str, Any]:
    """Everything ``helilab design --json`` prints and the bus's configuration replies carry."""
    prm, cfg = d.params, d.config
    obs_name = cfg.estimator if cfg.estimator in d.observers else "full"
    active = d.observers[obs_name]
    observers = {k: {"outputs": list(o.outputs), "L": _mat(o.L), "poles": _poles(o.poles)}
                 for k, o in d.observers.items()}
    return {
        "rig": prm.name, "mode": cfg.mode, "estimator": cfg.estimator, "dt": d.dt,
        "K1": prm.k1, "K2": prm.k2, "K3": prm.k3,
        "params": prm.derived(),
        "rig_params": {k: v for k, v in dataclasses.asdict(prm).items()},
        "pd": {"kpp": cfg.pd.kpp, "kpd": cfg.pd.kpd, "krp": cfg.pd.krp, "poles": _poles(d.pd_poles)},
        "lqr": {"K": _mat(d.lqr.K), "P": _mat(d.lqr.P), "poles": _poles(d.lqr.poles)},
        "lqr_i": {"K": _mat(d.lqr_i.K), "P": _mat(d.lqr_i.P), "poles": _poles(d.lqr_i.poles)},
        "observer": {"name": obs_name, "L": _mat(active.L), "poles": _poles(active.poles), **observers},
        "closed_loop": {"poles": _poles(d.closed_loop_poles(cfg.mode)),
                        "lqr": _poles(d.lqr.poles), "lqr_i": _poles(d.lqr_i.poles),
                        "pd": _poles(d.pd_poles)},
    }


def report_comparison(d: LabDesign) -> list[dict[str, Any]]:
    """Each number the report prints beside the one computed here; ``match`` to 2 decimals."""
    values = {"k_f": d.params.k_f, "k3": d.params.k3, "lqr.K": d.lqr.K, "lqr.P": d.lqr.P,
              "lqr_i.K": d.lqr_i.K, "lqr_i.P": d.lqr_i.P}
    rows = []
    for key, i, j, printed, note in REPORT_ENTRIES:
        v = values[key]
        ours = float(v if i is None else np.asarray(v)[i, j])
        name = key if i is None else f"{key}[{i},{j}]"
        match = abs(ours - printed) <= 0.0051 + 1e-9
        rows.append({"entry": name, "report": printed, "helilab": round(ours, 4), "match": match,
                     "why": "" if match else note.format(k1=d.params.k1)})
    return rows


def format_design(d: LabDesign) -> str:
    """Human-readable ``helilab design`` output."""
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    dd = design_to_dict(d)
    fmt = lambda M: np.array2string(np.asarray(M) + 0.0, prefix="    ")  # noqa: E731
    cp = lambda p: ", ".join(f"{z[0]:.4g}{z[1]:+.4g}j" if z[1] else f"{z[0]:.4g}" for z in p)  # noqa: E731
    out = [f"rig {dd['rig']}  mode {dd['mode']}  estimator {dd['estimator']}  dt {d.dt * 1e3:.3g} ms",
           f"K1 = {d.params.k1:.4f}   K2 = {d.params.k2:.4f}   K3 = {d.params.k3:.4f}   "
           f"K_f = {d.params.k_f:.4f} N/V",
           f"PD poles: {cp(dd['pd']['poles'])}",
           f"LQR  K =\n    {fmt(d.lqr.K)}\n     P =\n    {fmt(d.lqr.P)}\n     poles: {cp(dd['lqr']['poles'])}",
           f"LQR+I K =\n    {fmt(d.lqr_i.K)}\n     P =\n    {fmt(d.lqr_i.P)}\n     poles: {cp(dd['lqr_i']['poles'])}"]
    for name, o in d.observers.items():
        out.append(f"observer {name} (y = {', '.join(o.outputs)}) L =\n    {fmt(o.L)}\n     poles: {cp(_poles(o.poles))}")
    out.append("compared with the report:")
    for row in report_comparison(d):
        mark = "same" if row["match"] else "DIFFERS"
        why = f"  ({row['why']})" if row["why"] else ""
        out.append(f"  {row['entry']:<12} report {row['report']:>9.4g}  helilab {row['helilab']:>9.4g}  {mark}{why}")
    return "\n".join(out)
