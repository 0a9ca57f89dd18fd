"""Facts about recorded files the index can read where the recordings are at hand (one machine)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from backend.access.db import RECORDING_FILE


def local_file_facts(recordings: Path) -> Callable[[str, str], dict[str, Any]]:
    """``facts(rig, file)``: the size of ``recordings/<rig>/<file>`` (or ``recordings/<file>``) when it
    exists; nothing for a name that is no recording's (no path ever leaves the folder)."""
    root = Path(recordings).resolve()

    def facts(rig: str, file: str) -> dict[str, Any]:
        if not RECORDING_FILE.fullmatch(file) or "/" in rig or rig.startswith("."):
            return {}
        for path in (root / rig / file, root / file):
            if path.is_file():
                return {"size": path.stat().st_size}
        return {}

    return facts
