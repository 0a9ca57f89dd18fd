"""Designs kept on disk between backend starts, for labs started many times (a test run).

Off unless ``HELILAB_DESIGN_CACHE`` names a folder. There a backend's start looks for its
design under a hash of the rig's parameters, the configuration, the measurement variance and
the design code itself (every source file of ``plant/`` and ``backend/control/``), so a changed
rig, configuration or design code never reads an old design. Entries are pickled
:class:`~backend.control.designs.LabDesign` objects, written atomically (a temporary file
renamed into place); an entry that does not load, or loads as something else, is logged and
designed afresh. Only the backend's start reads it, never the loop.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.control.config import LabConfig
from backend.control.designs import LabDesign, design_lab
from plant.params import HeliParams

log = logging.getLogger(__name__)
ENV = "HELILAB_DESIGN_CACHE"
ROOT = Path(__file__).resolve().parent.parent.parent
CODE_FOLDERS = ("plant", "backend/control")     # what a design is computed by


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """A hash of the design code's sources: any edit there is a new version."""
    h = hashlib.sha256()
    for folder in CODE_FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            h.update(str(path.relative_to(ROOT)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def cache_key(params: HeliParams, cfg: LabConfig, measurement_var: NDArray[np.float64]) -> str:
    """The entry's name: rig, configuration, measurement variance and code version, hashed."""
    mvar = np.ascontiguousarray(measurement_var, dtype=np.float64)
    h = hashlib.sha256()
    for part in (repr(params).encode(), repr(cfg).encode(), mvar.tobytes(), code_version().encode()):
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()


def _load(path: Path, params: HeliParams, cfg: LabConfig) -> LabDesign | None:
    try:
        with path.open("rb") as f:
            design = pickle.load(f)
    except FileNotFoundError:
        return None
    except Exception as exc:           # a torn or foreign file: design afresh
        log.warning("design cache entry %s does not load (%s: %s): designing afresh", path.name,
                    type(exc).__name__, exc)
        return None
    if not isinstance(design, LabDesign) or design.params != params or design.config != cfg:
        log.warning("design cache entry %s holds another design: designing afresh", path.name)
        return None
    return design


def _store(folder: Path, path: Path, design: LabDesign) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".pickle")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(design, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except OSError as exc:             # a cache that cannot be written only costs time
        log.warning("could not write the design cache entry %s: %s", path, exc)


def cached_design(params: HeliParams, cfg: LabConfig, measurement_var: NDArray[np.float64],
                  folder: str | Path | None = None) -> LabDesign:
    """:func:`~backend.control.designs.design_lab` of the arguments, read from ``folder``'s
    entry if there is one (default ``$HELILAB_DESIGN_CACHE``; unset: no cache).

    A design error is raised as by ``design_lab`` and nothing is stored.
    """
    where = folder if folder is not None else os.environ.get(ENV, "")
    if not where:
        return design_lab(params, cfg, measurement_var)
    root = Path(where)
    path = root / f"{cache_key(params, cfg, measurement_var)}.pickle"
    design = _load(path, params, cfg)
    if design is None:
        design = design_lab(params, cfg, measurement_var)
        _store(root, path, design)
    return design
