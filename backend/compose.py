"""Composition root: the one place that builds rigs, designs, plants, loops and buses from files."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from backend.closedloop import run, scenario_metrics
from backend.config import LabConfig, load_config
from backend.lab_design import LabDesign, design_lab
from backend.scenarios import SCENARIOS
from plant.params import HeliParams, load_rig
from plant.sim import SimConfig, Simulator

if TYPE_CHECKING:
    import numpy as np
    import zenoh

    from backend.loop_process import LoopSpec
    from plant.interface import Plant


def load_design(rig: str | Path = "default", config: str | Path | None = None,
                patch: dict | None = None, sim_config: SimConfig = SimConfig()) -> LabDesign:
    """Rig + configuration file (+ patch) -> the full design, Kalman noise from the simulator."""
    prm = load_rig(rig)
    cfg = load_config(config)
    if patch:
        cfg = cfg.updated(patch)
    return design_lab(prm, cfg, measurement_variance(prm, cfg, sim_config))


def measurement_variance(prm: HeliParams, cfg: LabConfig, sim_config: SimConfig) -> "np.ndarray":
    """The simulator's measurement noise model, for the Kalman filter's R."""
    return Simulator(prm, cfg.dt, sim_config).measurement_variance()


def run_scenario(rig: str, config: str | None, mode: str, estimator: str, scenario: str,
                 duration: float | None, out: Path | None, seed: int, ideal: bool) -> int:
    """``helilab sim``: fly, write CSV, print step metrics."""
    import time

    sc = SCENARIOS[scenario]
    if mode not in sc.modes:
        raise SystemExit(f"helilab sim: scenario {scenario!r} is for controllers {list(sc.modes)}, not {mode!r}")
    sim_config = SimConfig.ideal(seed=seed) if ideal else SimConfig(seed=seed)
    patch = {"mode": mode, "estimator": estimator, **{k: v for k, v in sc.overrides.items() if k == mode}}
    design = load_design(rig, config, patch, sim_config)
    t0 = time.perf_counter()
    log = run(design, sc, sim_config, duration)
    wall = time.perf_counter() - t0
    if out is not None:
        log.write_csv(out)
    simulated = len(log.t) * design.dt
    print(f"{scenario}: {mode} + {estimator}, {simulated:.1f} s simulated in {wall:.2f} s "
          f"({simulated / wall:.0f}x real time){f', wrote {out}' if out else ''}")
    for name, m in scenario_metrics(log, sc).items():
        settle = "not within the run" if m.settling_time != m.settling_time else f"{m.settling_time:.3f} s"
        print(f"  {name}: rise {m.rise_time:.3f} s, overshoot {m.overshoot:.1f} %, "
              f"settling (2 %) {settle}, steady-state error {m.steady_state_error:.4g}")
    return 0


def build_plant(spec: "LoopSpec", session: "zenoh.Session") -> "Plant":
    """The plant the loop flies, by configuration: nothing else knows which one it is."""
    from plant.interface import SimPlant
    from plant.zenoh_plant import ZenohPlant

    prm = spec.design.params
    if spec.plant == "sim":
        return SimPlant(prm, spec.design.dt, spec.sim_config)
    if spec.plant == "zenoh":
        return ZenohPlant(prm, session, spec.rig, spec.plant_timeout_s)
    raise ValueError(f"unknown plant {spec.plant!r}: choose 'sim' or 'zenoh'")


def rig_key(prm: HeliParams) -> str:
    """The rig's key chunk on the bus: its name, lowercased."""
    from backend.bus.keys import check_rig

    return check_rig(prm.name.lower())


def backend_spec(rig: str, config: str | None, plant: str, mode: str, listen: list[str], connect: list[str],
                 rate: float | None = None, spin: bool = False, seed: int = 0,
                 realtime: bool = False) -> "tuple[LoopSpec, np.ndarray]":
    """Design at start-up (a bad file fails here, before anything moves) and the loop's spec."""
    from backend.loop_process import LoopSpec

    sim_config = SimConfig(seed=seed)
    patch = {"rate_hz": rate} if rate else None
    design = load_design(rig, config, patch, sim_config)
    spec = LoopSpec(rig=rig_key(design.params), design=design, plant=plant, mode=mode,
                    listen=tuple(listen), connect=tuple(connect), spin=spin, sim_config=sim_config,
                    realtime=realtime)
    return spec, measurement_variance(design.params, design.config, sim_config)
