"""Benchmark: allocate_brakes against daqp on the same problems (run: python bench/bench_allocation.py).

Prints times and ratios measured in the same run (the machines are noisy) and the agreement.
daqp gets its best case: the native API with buffers built once and only the cost vector and
bounds rewritten per problem. Both sides get one untimed call first: with numba installed the
first allocation of a process loads the compiled kernels (``allocate_first_call_ms``, reported
apart), a one-off cost that is not per problem.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import daqp
import numpy as np

import passivebot as pb
from passivebot.brakes import torque_bounds


def problems(n: int, seed: int = 0) -> tuple[pb.OmniRobot, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    robot = pb.OmniRobot()
    nu = rng.normal(0, 0.3, (n, 3)) * [1, 1, 2]
    w = robot.wheel_speeds(nu)
    w[rng.random((n, 3)) < 0.05] = 0.0
    fv = rng.normal(0, 150, (n, 2))
    return robot, w, fv


class DaqpAllocator:
    """The same projection as a QP in torques: min |A tau - Fv|^2, m.tau = 0, bounds from eq. 1."""

    def __init__(self, robot: pb.OmniRobot) -> None:
        jt = np.array(robot.wheel_jacobian.T)
        self.a = jt[:2].copy()
        m = jt[2].copy()
        self.h = self.a.T @ self.a + np.outer(m, m)
        self.f = np.zeros(3)
        # Rows: 3 simple bounds (the first elements), then the moment equality.
        self.cons = np.ascontiguousarray(m[None, :])
        self.bu = np.zeros(4)
        self.bl = np.zeros(4)
        self.sense = np.zeros(4, dtype=np.int32)
        self.sense[3] = 5

    def __call__(self, lo: np.ndarray, hi: np.ndarray, fv: np.ndarray) -> np.ndarray:
        np.matmul(-self.a.T, fv, out=self.f)
        self.bl[:3] = lo
        self.bu[:3] = hi
        x, _, flag, _ = daqp.solve(self.h, self.f, self.cons, self.bu, self.bl, self.sense)
        if flag != 1:
            raise RuntimeError(f"daqp exit flag {flag}")
        return np.asarray(x)


def run(n_single: int = 1000, n_batch: int = 100_000, *, tiny: bool = False) -> dict[str, float]:
    if tiny:
        n_single, n_batch = 50, 2000
    robot, w, fv = problems(n_single)
    lo, hi = torque_bounds(robot, w)
    ref = DaqpAllocator(robot)
    ref(lo[0], hi[0], fv[0])
    t0 = time.perf_counter()
    pb.allocate_brakes(robot, w[0], fv[0])
    pb.allocate_brakes(robot, w[:2], fv[:2])
    t_first = time.perf_counter() - t0
    taus_ref = np.empty((n_single, 3))
    t0 = time.perf_counter()
    for i in range(n_single):
        taus_ref[i] = ref(lo[i], hi[i], fv[i])
    t_daqp = (time.perf_counter() - t0) / n_single

    taus = np.empty((n_single, 3))
    t0 = time.perf_counter()
    for i in range(n_single):
        taus[i] = pb.allocate_brakes(robot, w[i], fv[i]).torques
    t_single = (time.perf_counter() - t0) / n_single

    robot, wb, fb = problems(n_batch, seed=1)
    t0 = time.perf_counter()
    pb.allocate_brakes(robot, wb, fb)
    t_batch = (time.perf_counter() - t0) / n_batch

    f_err = np.max(np.abs(taus @ ref.a.T - taus_ref @ ref.a.T)) / (robot.max_brake_torque / robot.radii[0])
    return {
        "daqp_us_per_problem": t_daqp * 1e6,
        "allocate_single_us": t_single * 1e6,
        "allocate_batch_us_per_problem": t_batch * 1e6,
        "allocation_speedup_vs_daqp": t_daqp / t_single,
        "allocation_batch_speedup_vs_daqp": t_daqp / t_batch,
        "allocation_max_error": float(f_err),
        "allocate_first_call_ms": t_first * 1e3,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    args = parser.parse_args()
    res = run()
    if args.json:
        print(json.dumps(res))
        return
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"numpy {np.__version__}")
    for k, v in res.items():
        print(f"{k:36s} {v:12.4g}")


if __name__ == "__main__":
    main()
