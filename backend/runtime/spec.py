"""What the loop process is started with: one picklable spec, designed before anything moves."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from backend.bus.keys import rig_key
from backend.control.config import load_config
from backend.control.designs import LabDesign, measurement_variance
from backend.runtime.design_cache import cached_design
from plant.params import load_rig, rig_path
from plant.rigfile import load_sim_truth
from plant.sim.simulator import SimConfig


@dataclass(frozen=True)
class LoopSpec:
    """Everything the loop process needs, picklable."""

    rig: str                      # key chunk
    design: LabDesign
    plant: str = "sim"            # a name from plant.io.factory.PLANTS
    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    spin: bool = False            # spin-wait the last fraction of each period (real hardware)
    realtime: bool = False        # ask the OS for real-time scheduling (SCHED_FIFO, else nice -10)
    sim_config: SimConfig = SimConfig()
    plant_timeout_s: float = 0.05
    deadman_s: float = 0.5
    log_level: str = "info"
    auth: tuple[str, str] | None = None   # (user, password) the sessions sign in to the router with
    leases: bool = False          # obey the lease authority: writes must carry the lease's epoch and key
    lease_secret: str = field(default="", repr=False)   # the lab file's: it makes each lease's key
    rig_file: str = ""            # the rig file the design was read from (a calibration writes it)
    shm_path: str = ""            # the service's shared memory (backend.runtime.shm), set when it starts the loop
    cpu: int | None = None        # the CPU the loop process is pinned to, if any


def backend_spec(rig: str, config: str | None, plant: str, mode: str, listen: list[str], connect: list[str],
                 rate: float | None = None, spin: bool = False, seed: int = 0,
                 realtime: bool = False, log_level: str = "info",
                 auth: tuple[str, str] | None = None, leases: bool = False,
                 sim_truth: str | None = None, lease_secret: str = "") -> tuple[LoopSpec, np.ndarray]:
    """Design at start-up (a bad file fails here, before anything moves) and the loop's spec.

    ``sim_truth``: a rig file the simulated plant flies instead of ``rig`` (with its ``[sim]``
    imbalance and noise, :func:`plant.rigfile.load_sim_truth`): a rig whose file is off.
    ``lease_secret``: the lab file's (an open bus has none: its keys are the empty secret's).
    """
    sim_config = SimConfig(seed=seed)
    if sim_truth:
        truth, overrides = load_sim_truth(sim_truth)
        sim_config = replace(sim_config, truth=truth, **overrides)  # type: ignore[arg-type]
    params = load_rig(rig)
    cfg = load_config(config)
    if rate:
        cfg = cfg.updated({"rate_hz": rate})
    mvar = measurement_variance(params, cfg, sim_config)
    design = cached_design(params, cfg, mvar)     # as load_design, remembered if HELILAB_DESIGN_CACHE is set
    spec = LoopSpec(rig=rig_key(design.params.name), design=design, plant=plant, mode=mode,
                    listen=tuple(listen), connect=tuple(connect), spin=spin, sim_config=sim_config,
                    realtime=realtime, log_level=log_level, auth=auth, leases=leases, lease_secret=lease_secret,
                    rig_file=str(rig_path(rig).resolve()))
    return spec, mvar
