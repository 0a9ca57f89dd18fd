"""Run ``studio_read.mjs``: a recording read by the libraries Foxglove Studio reads MCAP with."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "studio_read.mjs"


def studio_read(path: Path) -> dict:
    """What the node reader found in ``path``; fails (never skips) when node or its packages are missing."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is not installed: the Studio-reader tests need Debian's nodejs and npm "
                    "(.ci/run installs them; by hand: apt-get install nodejs npm)")
    if not (HERE / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"the npm packages are missing: run 'npm ci --prefix {HERE.relative_to(HERE.parents[1])}' "
                    "(.ci/run does)")
    out = subprocess.run([node, str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)
