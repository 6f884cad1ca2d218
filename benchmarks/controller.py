"""Cost of one control step: estimator update, position controller, attitude controller and
allocation, for each controller.

    .venv/bin/python -m benchmarks.controller [--steps N]

The inputs come from a real closed-loop flight (the ideal model hovering and then flying
the 1.2 m/s figure-eight), so the branches taken are those of flight. Per control step
(100 Hz) the estimator takes one mocap pose (120 Hz) and three IMU samples (300 Hz) and
predicts the state; the controller and the allocation then run once. Each step is timed
with ``perf_counter_ns``; the last stdout line is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from companion.config import load_estimator, load_gains, load_vehicle
from companion.control.allocation import Allocator
from companion.control.geometric import GeometricController
from companion.control.paper import PaperController
from companion.estimation.estimator import StateEstimator
from companion.frames import matrix_to_quat
from companion.planning.references import FigureEight
from companion.types import ImuSample, MocapSample, RotorCommand, VehicleState
from sim.ideal import IdealModel
from sim.vehicle import TrueVehicle


def _record_inputs(steps: int) -> list[tuple[float, MocapSample, list[ImuSample]]]:
    """Fly the ideal model (true state, paper controller) and keep sensor samples."""
    nominal = load_vehicle("quadro_xl")
    gains = load_gains()
    ref_path = FigureEight(1.2, (0.0, 0.0, 1.2), start_time_s=1.0)
    p0 = ref_path.position(0.0)
    model = IdealModel(
        TrueVehicle.paper(nominal),
        VehicleState(0.0, p0, np.zeros(3), np.eye(3), np.zeros(3)),
        physics_dt_s=1.0 / 300.0,
    )
    hover = np.sqrt(1.588 * 9.81 / (4 * nominal.c_T_N_s2))
    model.reset(model.state, np.full(4, hover))
    ctrl = PaperController(nominal, gains.paper)
    alloc = Allocator(nominal)
    rng = np.random.default_rng(1)
    out: list[tuple[float, MocapSample, list[ImuSample]]] = []
    cmd = RotorCommand(np.full(4, hover))
    for k in range(steps):
        t = k * 0.01
        imus = []
        for _ in range(3):
            model.step(cmd, 1.0 / 300.0)
            imus.append(model.imu())
        s = model.state
        mocap = MocapSample(
            t_s=s.t_s - 0.008,
            p_enu_m=s.p_enu_m + rng.normal(0.0, 0.001, 3),
            q_enu_flu=matrix_to_quat(s.R_enu_flu),
        )
        o = ctrl.step(s, ref_path.sample(t), t)
        cmd = RotorCommand(alloc.allocate(o.thrust_N, o.tau_d_flu_N_m).omega_rad_s)
        out.append((s.t_s, mocap, imus))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000, help="control steps per controller")
    args = ap.parse_args(argv)
    print(
        f"recording {args.steps} steps of sensor data from a simulated flight...", file=sys.stderr
    )
    inputs = _record_inputs(args.steps)
    nominal = load_vehicle("quadro_xl")
    gains = load_gains()
    ref_path = FigureEight(1.2, (0.0, 0.0, 1.2), start_time_s=1.0)
    refs = [ref_path.sample(t) for t, _, _ in inputs]
    results = {}
    for ctrl in (
        PaperController(nominal, gains.paper),
        GeometricController(nominal, gains.geometric),
    ):
        est = StateEstimator(load_estimator())
        alloc = Allocator(nominal)
        times_ns = []
        for (t, mocap, imus), ref in zip(inputs, refs, strict=True):
            t0 = time.perf_counter_ns()
            for imu in imus:
                est.add_imu(imu)
            est.add_mocap(mocap)
            state = est.estimate(t)
            o = ctrl.step(state, ref, t)
            alloc.allocate(o.thrust_N, o.tau_d_flu_N_m)
            times_ns.append(time.perf_counter_ns() - t0)
        us = np.asarray(times_ns[100:]) / 1e3  # skip warm-up
        results[ctrl.name] = {
            "median_us": round(float(np.median(us)), 1),
            "p99_us": round(float(np.percentile(us, 99)), 1),
        }
        print(f"{ctrl.name}: median {results[ctrl.name]['median_us']} us", file=sys.stderr)
    print(
        json.dumps({"benchmark": "controller", "steps": len(inputs) - 100, "controllers": results})
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
