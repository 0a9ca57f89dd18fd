"""``helilab foxglove``: Foxglove's own WebSocket server fed from a rig's bus; the recorder's 3D channels."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable
from typing import Any

from backend.cli.common import net_args, rig_key_of

log = logging.getLogger("backend.cli")


def recorder_channels(rig: str) -> Callable[[], Any]:
    """A factory of the rig's transform and scene channels, one derivation per recorded session.

    ``rig`` is a bundled rig name or a rig file (its lengths size the scene).
    """
    from backend.foxglove.rig import rig_channels
    from plant.params import load_rig

    prm, name = load_rig(rig), rig_key_of(rig)
    return lambda: rig_channels(prm, name)
