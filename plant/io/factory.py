"""Picking a plant by name: the one place that knows which plants exist.

======  ==========================================================  ==========================
name    plant                                                       needs
======  ==========================================================  ==========================
sim     the simulator in lockstep with the loop                     the loop period, SimConfig
zenoh   a rig speaking the I/O protocol over the bus                a session and its two keys
hil     a Quanser HIL board, paced by its clock (Quanser's SDK)     the rig file's ``[hil]``
hil-    the same adapter on the emulated board                      the rig file's ``[hil]``,
emul.                                                               SimConfig
======  ==========================================================  ==========================

``hil`` imports Quanser's SDK only here, when chosen; ``hil-emulator`` never needs it.
"""

from __future__ import annotations

from typing import Any

from plant.io.interface import Plant
from plant.params import HeliParams
from plant.sim.simulator import SimConfig

PLANTS = ("sim", "zenoh", "hil", "hil-emulator")


def make_plant(name: str, params: HeliParams, dt: float, sim_config: SimConfig = SimConfig(),
               session: Any = None, encoders_key: str = "", volts_key: str = "",
               timeout_s: float = 0.05) -> Plant:
    """The plant called ``name`` (see the table); ValueError for an unknown name."""
    if name == "sim":
        from plant.io.sim_plant import SimPlant

        return SimPlant(params, dt, sim_config)
    if name == "zenoh":
        from plant.io.zenoh_plant import ZenohPlant

        if session is None or not encoders_key or not volts_key:
            raise ValueError("the zenoh plant needs a session, its encoders key and its volts key")
        return ZenohPlant(params, session, encoders_key, volts_key, timeout_s)
    if name in ("hil", "hil-emulator"):
        from plant.io.quanser_hil import QuanserHIL

        hardware = None
        if name == "hil-emulator":
            from plant.io.hil_emulator import emulated_hardware

            hardware = emulated_hardware(params, sim_config)
        return QuanserHIL(params, dt, hardware)
    raise ValueError(f"unknown plant {name!r}: choose from {list(PLANTS)}")
