"""Foxglove: the rig's transforms and scene for the 3D panel, the layout, and the live server.

Only ``backend.cli`` imports this package: it hands :func:`backend.foxglove.rig.rig_channels`
to the recorder and runs :mod:`backend.foxglove.server` for ``helilab foxglove``.
"""
