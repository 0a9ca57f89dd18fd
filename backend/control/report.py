"""A design compared with the numbers the lab report prints, and why they differ where they do."""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.control.designs import LabDesign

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
