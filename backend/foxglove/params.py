"""The lab's configuration and design as Foxglove parameters, and parameter sets as configuration patches.

Parameters are named by their place in the configuration reply:

- ``config.<entry>`` for every leaf of the active configuration (``config.mode``,
  ``config.lqr.q``, ``config.pd.kpp``, ...): settable (with ``--allow-tuning``);
- ``design.<entry>`` for what the design made of it (``design.lqr.K``, ``design.lqr.poles``,
  ``design.observer.L``, ``design.closed_loop.poles``, ``design.K1`` ...): read only.

A set is checked here for what a client could send that the configuration service should never
see (unknown or read-only names, too many or too long, nested values, non-finite numbers) and
turned into one nested patch; the service then validates it as it does the console's.
"""

from __future__ import annotations

import math
from typing import Any

from foxglove import Parameter, ParameterType

from backend.control.modes import MODES

CONFIG = "config."
DESIGN = "design."
MAX_NAMES = 64          # parameters in one request
MAX_NAME_LEN = 128      # characters of one name
MAX_ARRAY = 64          # entries of one array value
# each designed mode's entries (backend.control.modes), between the linear gains and the observer
DESIGN_ENTRIES = ("K1", "K2", "K3", *(f"{m.name}.{entry}" for m in MODES for entry, _ in m.gains),
                  "observer.name", "observer.L", "observer.poles", "closed_loop.poles")


class ParameterError(ValueError):
    """A parameter set refused before it reaches the configuration service."""


class TuningRefused(ValueError):
    """``--allow-tuning`` on a lab whose rigs obey leases: refused at start."""

    user_facing = True   # the command prints it and exits 2


def check_tuning(allow_tuning: bool, signed_in: bool) -> None:
    """Refuse ``--allow-tuning`` on a lab with sign-in: there a configuration change is the lease
    holder's alone (``config/set`` with the lease's key), which the operator's console sends, and
    Foxglove's bridge signs in as the read-only ``observer``. An open lab (no sign-in) may tune."""
    if allow_tuning and signed_in:
        raise TuningRefused("--allow-tuning: this lab signs its processes in and its rigs obey leases, so a "
                            "configuration change is the lease holder's: tune in the console (Apply) while you "
                            "hold the rig's lease; Foxglove serves this lab read only (drop --allow-tuning)")


def _leaves(tree: dict[str, Any], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out |= _leaves(value, f"{prefix}{key}.")
        else:
            out[prefix + key] = value
    return out


def _get(tree: dict[str, Any], dotted: str) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _parameter(name: str, value: Any) -> Parameter:
    """A parameter with its float types kept (whole floats would read back as integers)."""
    if isinstance(value, bool) or isinstance(value, (int, str)):
        return Parameter(name, value=value)
    if isinstance(value, float):
        return Parameter(name, value=value, type=ParameterType.Float64)
    if isinstance(value, (list, tuple)):
        items = list(value)
        if items and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            return Parameter(name, value=[float(v) for v in items], type=ParameterType.Float64Array)
        if all(isinstance(v, (list, tuple)) for v in items):       # matrices and pole lists: rows
            return Parameter(name, value=[[float(x) for x in row] for row in items])
        return Parameter(name, value=items)
    return Parameter(name, value=str(value))


def lab_parameters(config: dict[str, Any], design: dict[str, Any]) -> dict[str, Parameter]:
    """Every ``config.*`` leaf and the ``design.*`` entries of one configuration reply, by name."""
    params = {name: _parameter(name, value) for name, value in _leaves(config, CONFIG).items()}
    for entry in DESIGN_ENTRIES:
        value = _get(design, entry)
        if value is not None:
            params[DESIGN + entry] = _parameter(DESIGN + entry, value)
    return params


def _checked(name: str, value: Any) -> Any:
    """A native parameter value as configuration JSON: scalars and flat arrays, finite numbers."""
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ParameterError(f"{name}: {value} is not a finite number")
        return value
    if isinstance(value, list):
        if len(value) > MAX_ARRAY:
            raise ParameterError(f"{name}: at most {MAX_ARRAY} entries, got {len(value)}")
        if any(isinstance(v, (list, dict)) for v in value):
            raise ParameterError(f"{name}: nested values are not configuration entries")
        return [_checked(name, v) for v in value]
    raise ParameterError(f"{name}: a number, true/false, a string or a flat list, got {type(value).__name__}")


def patch_from(sets: list[tuple[str, Any]], config: dict[str, Any]) -> dict[str, Any]:
    """One nested configuration patch from (name, native value) pairs.

    Raises :class:`ParameterError` for a read-only or unknown name, too many or too long names,
    or a value no configuration entry could hold.
    """
    if not sets:
        raise ParameterError("no parameters to set")
    if len(sets) > MAX_NAMES:
        raise ParameterError(f"at most {MAX_NAMES} parameters at once, got {len(sets)}")
    known = _leaves(config, CONFIG)
    patch: dict[str, Any] = {}
    for name, value in sets:
        if not isinstance(name, str) or len(name) > MAX_NAME_LEN:
            raise ParameterError(f"parameter names are strings of at most {MAX_NAME_LEN} characters")
        if name.startswith(DESIGN):
            raise ParameterError(f"{name} is read only: it follows from the configuration")
        if name not in known:
            raise ParameterError(f"unknown parameter {name!r}: the settable ones are config.*")
        node = patch
        *path, leaf = name[len(CONFIG):].split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = _checked(name, value)
    return patch
