"""Per-step cost of the plant at n = 2, 8, 32 robots, against daqp alone on the same box QPs.

Run: ``.venv/bin/python bench/bench_plant.py [--steps 400] [--repeat 3]``.

For each n, a stick-slip run (a pushing human, brakes modulated around their holding level)
is recorded. Then, on the recorded states, we time (a) ``Plant.step`` (model assembly, free
velocity, the brake QP and its exact polish, integration, odometry, bookkeeping) and (b)
``daqp.solve`` called directly on the same regularised box QPs, and print the ratio (a)/(b):
the overhead of everything that is not the QP solver itself. Times are CPU time of this
process (``time.process_time``, best of ``--repeat``), so other load on the machine inflates
them less than wall time would.
"""

from __future__ import annotations

import argparse
import math
import os
import time

# The step is a chain of small dense operations: multithreaded BLAS only adds overhead (and
# thrashes on a busy machine). Must be set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import daqp
import numpy as np

from passivebot.plant import REGULARISATION, Plant, PlantParams, PlantState, RobotParams
from passivebot.plant.stepper import reference_step, velocity_step


def _params(n: int) -> PlantParams:
    # Robots on an ellipse under a long object; one handle at the rear.
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    att = tuple((0.9 * math.cos(a), 0.4 * math.sin(a)) for a in ang)
    return PlantParams(robots=tuple(RobotParams() for _ in range(n)), attachments=att, handles=((-1.0, 0.0),))


def _commands(n: int, t: float) -> np.ndarray:
    base = 0.05 + 0.04 * np.sin(3 * t + np.arange(3 * n).reshape(n, 3))
    return np.asarray(np.clip(base, 0.0, 5.6))


def _force(t: float, n: int) -> np.ndarray:
    return np.array([[12.0 * n * (1 + math.sin(2 * t)), 4.0 * n * math.cos(1.5 * t)]])


def _record(plant: Plant, steps: int) -> list[tuple[PlantState, np.ndarray, np.ndarray]]:
    n = plant.params.n_robots
    s = plant.reset()
    out = []
    for _ in range(steps):
        cmd, f = _commands(n, s.t), _force(s.t, n)
        out.append((s, cmd, f))
        s = plant.step(s, cmd, f)
    return out


def _qps(plant: Plant, record: list[tuple[PlantState, np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, ...]]:
    """The box QPs the stepper solves on the recorded states (as in brake_qp)."""
    m, h = plant.model, plant.params.dt
    qps = []
    for s, cmd, f in record:
        asm = m.assemble(s.q, s.v)
        A_inv = np.linalg.inv(asm.mass_matrix)
        Qh = m.human_generalized_force(s.q, f)
        v_free = A_inv @ (asm.mass_matrix @ s.v + h * (Qh - asm.velocity_terms))
        W = asm.wheel_map
        H = W @ A_inv @ W.T
        H = 0.5 * (H + H.T)
        H.flat[:: H.shape[0] + 1] += REGULARISATION * H.diagonal().max()
        b = h * cmd.reshape(-1)
        qps.append((H, W @ v_free, np.zeros((0, b.size)), b, -b))
    return qps


def _best(fn: object, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()  # type: ignore[operator]
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    # Machine calibration: the cost of one tiny numpy operation (about 0.3 us on an idle core);
    # the plant step is dominated by such calls, so its time scales with this on a loaded machine.
    a = np.ones(5)
    t_op = _best(lambda: [a + a for _ in range(10_000)], 5) / 10_000 * 1e6
    print(f"reference: one 5-element numpy addition takes {t_op:.2f} us here")
    print(f"{'n':>4} {'plant step [us]':>16} {'daqp alone [us]':>16} {'ratio':>7} {'stuck wheels':>13}")
    for n in (2, 8, 32):
        plant = Plant(_params(n))
        rec = _record(plant, args.steps)
        qps = _qps(plant, rec)

        def run_steps(plant: Plant = plant, rec: list = rec) -> None:  # type: ignore[type-arg]
            for s, cmd, f in rec:
                plant.step(s, cmd, f)

        def run_daqp(qps: list = qps) -> None:  # type: ignore[type-arg]
            for H, f, A, bu, bl in qps:
                daqp.solve(H, f, A, bu.copy(), bl)

        t_step = _best(run_steps, args.repeat) / len(rec) * 1e6
        t_qp = _best(run_daqp, args.repeat) / len(qps) * 1e6
        stuck = np.mean([np.mean(np.abs(plant.step(s, c, f).wheel_speeds) < 1e-9) for s, c, f in rec[::10]])
        print(f"{n:>4} {t_step:>16.1f} {t_qp:>16.1f} {t_step / t_qp:>7.2f} {stuck:>13.0%}")
        if n == 2:
            print(
                f"     20 000 steps at n = 2 (20 s at 1 kHz): {t_step * 2e4 / 1e6:.2f} s; "
                f"step / reference op = {t_step / t_op:.0f}"
            )
            # The velocity step alone: as Plant.step runs it (compiled when numba is on) and by
            # the numpy + LAPACK + daqp reference.
            md, h = plant.model, plant.params.dt
            vargs = [(np.asarray(s.q), np.asarray(s.v), c, f) for s, c, f in rec]

            def run_vstep(fn: object, vargs: list = vargs, md: object = md, h: float = h) -> None:  # type: ignore[type-arg]
                for q, v, c, f in vargs:
                    fn(md, q, v, c, f, h)  # type: ignore[operator]

            t_fast = _best(lambda: run_vstep(velocity_step), args.repeat) / len(rec) * 1e6
            t_ref = _best(lambda: run_vstep(reference_step), args.repeat) / len(rec) * 1e6
            print(f"     velocity_step: {t_fast:.1f} us (reference numpy + daqp path: {t_ref:.1f} us)")


if __name__ == "__main__":
    main()
