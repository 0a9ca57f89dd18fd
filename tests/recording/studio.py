"""Run ``studio_read.mjs``: a recording read by the libraries Foxglove Studio reads MCAP with."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "studio_read.mjs"


def studio_read(path: Path, node: str) -> dict:
    """What the node reader found in ``path``; ``node`` is the ``node`` fixture's (which fails, never
    skips, when node or its packages are missing)."""
    out = subprocess.run([node, str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)
