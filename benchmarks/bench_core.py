"""Core benchmarks: cost per tick, real-time factor, solve_ivp side by side, batched sweep.

Run: ``python benchmarks/bench_core.py`` (prints a table; nothing here is a pass/fail test).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backend.sim.runs import run  # noqa: E402
from backend.control.designs import load_design  # noqa: E402
from backend.control.synthesis import lqr, reference_gain  # noqa: E402
from backend.control.pipeline import Pipeline  # noqa: E402
from backend.sim.scenarios import SCENARIOS  # noqa: E402
from backend.sim.sweep import sweep_lqr  # noqa: E402
from benchmarks.table import Table  # noqa: E402
from plant.io.sim_plant import SimPlant  # noqa: E402
from plant.model import Coefficients, accelerations, part3_model  # noqa: E402
from plant.sim.simulator import SimConfig, Simulator  # noqa: E402


def per_tick_us(mode: str, estimator: str, n: int = 20000) -> float:
    d = load_design(patch={"mode": mode, "estimator": estimator})
    plant = SimPlant(d.params, d.dt, SimConfig())
    plant.sim.reset(np.zeros(6), motors=(d.params.v_s_star / 2,) * 2)
    pipe = Pipeline(d)
    pipe.arm()
    r = np.array([0.05, 0.02, 0, 0, 0, 0])
    t0 = time.perf_counter()
    for _ in range(n):
        out = pipe.tick(plant.read(), r)
        plant.write(out.volts)
    return (time.perf_counter() - t0) / n * 1e6


def realtime_factor(seconds: float = 60.0) -> float:
    d = load_design(patch={"mode": "lqr_i", "estimator": "full"})
    t0 = time.perf_counter()
    run(d, SCENARIOS["joystick_script"], SimConfig(), duration=seconds)
    return seconds / (time.perf_counter() - t0)


def closed_loop_with(step_plant, d, seconds: float) -> tuple[np.ndarray, float, float]:
    """The LQR + I loop with exact state feedback; ``step_plant(x, u) -> x`` integrates one dt.

    Returns the states, the loop's wall time and the part of it spent integrating.
    """
    pipe = Pipeline(d)
    pipe.arm()
    x = np.zeros(6)
    r = np.array([0.2, 0.05, 0, 0, 0, 0])
    n = int(seconds / d.dt)
    xs = np.empty((n, 6))
    clock = time.perf_counter
    t0 = clock()
    integrating = 0.0
    for k in range(n):
        out = pipe.tick(x[[0, 2, 4]], r)
        t1 = clock()
        x = step_plant(x, out.volts)
        integrating += clock() - t1
        xs[k] = x
    return xs, clock() - t0, integrating


def ivp_side_by_side(seconds: float = 60.0) -> list[tuple[str, float, float, float]]:
    """Our RK4 versus scipy solve_ivp (RK45) per tick, error against a DOP853 rtol 1e-11 run."""
    d = load_design(patch={"mode": "lqr_i", "estimator": "derivative"})
    prm, dt = d.params, d.dt
    c = Coefficients.from_params(prm)

    def f(_t, x, vs, vd):
        pdd, edd, ldd = accelerations(x[0], x[1], x[2], x[3], x[5], vs, vd, c)
        return [x[1], pdd, x[3], edd, x[5], ldd]

    def ivp(method, rtol, atol):
        def step(x, u):
            sol = solve_ivp(f, (0.0, dt), x, method=method, rtol=rtol, atol=atol,
                            args=(u[0] + u[1], u[0] - u[1]))
            return sol.y[:, -1]
        return step

    sim = Simulator(prm, dt, SimConfig.ideal())

    def ours(x, u):
        sim.reset(x)
        sim.step(u)
        return sim.state

    ref_seconds = 10.0
    ref = closed_loop_with(ivp("DOP853", 1e-11, 1e-13), d, ref_seconds)[0]
    rows = []
    xs, wall, integ = closed_loop_with(ours, d, seconds)
    err_ours = float(np.abs(xs[: len(ref)] - ref).max())
    rows.append(("helilab RK4", wall, integ, err_ours))
    # the loosest tolerance at which solve_ivp is as accurate as the fixed-step RK4
    for rtol in (1e-3, 1e-5, 1e-7, 1e-9, 1e-11):
        xs_i = closed_loop_with(ivp("RK45", rtol, rtol * 1e-2), d, ref_seconds)[0]
        err = float(np.abs(xs_i - ref).max())
        if err <= max(err_ours, 1e-12) or rtol == 1e-11:
            _, wall_i, integ_i = closed_loop_with(ivp("RK45", rtol, rtol * 1e-2), d, seconds)
            rows.append((f"solve_ivp RK45 rtol {rtol:g}", wall_i, integ_i, err))
            break
    return rows


def batch_sweep(n_sets: int = 1000, seconds: float = 5.0) -> float:
    d = load_design()
    A, B, C = part3_model(d.params)
    rng = np.random.default_rng(0)
    Ks, Ps = [], []
    for _ in range(n_sets):
        K, _, _ = lqr(A, B, np.array([20.0, 10.0, 50.0]) * rng.uniform(0.2, 5, 3), [0.1, 1.0])
        Ks.append(K)
        Ps.append(reference_gain(A, B, K, C))
    K, P = np.array(Ks), np.array(Ps)
    t0 = time.perf_counter()
    sweep_lqr(d.params, K, P, np.array([0.1, 0.05]), seconds, d.dt)
    return n_sets * seconds / (time.perf_counter() - t0)


def main() -> None:
    table = Table("Core (one process, no bus)")
    for mode, est in (("lqr", "full"), ("lqr_i", "full"), ("lqr_i", "elev_travel"), ("pd", "derivative")):
        table.measure(f"plant + {mode} + {est}", lambda mode=mode, est=est: [
            (f"plant + {mode} + {est}", f"{per_tick_us(mode, est):.1f} us/tick", "<= 30 us")])
    table.measure("60 s closed loop at 500 Hz", lambda: [
        ("60 s closed loop at 500 Hz", f"{realtime_factor():.0f}x real time", ">= 100x")])

    def side_by_side():
        ivp_rows = ivp_side_by_side()
        _, ours_wall, ours_integ, _ = ivp_rows[0]
        for name, wall, integ, err in ivp_rows:
            yield (f"60 s LQR+I loop, {name}", f"{wall:.2f} s (plant {integ:.2f} s), err {err:.0e}",
                   "" if name.startswith("helilab") else
                   f"loop {wall / ours_wall:.1f}x, plant {integ / ours_integ:.0f}x slower (>= 10x)")

    table.measure("60 s LQR+I loop", side_by_side)
    table.measure("batched sweep", lambda: [
        ("batched sweep, 1000 LQR gain sets", f"{batch_sweep():.0f} sim s / wall s", ">= 5000")])


if __name__ == "__main__":
    main()
