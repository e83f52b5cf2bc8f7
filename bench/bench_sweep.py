"""Parallel efficiency of a sweep: the same cases on 2 worker processes vs 1 (wall time)."""

from __future__ import annotations

import tempfile
import time

from common import scenario_with_robots


def sweep_seconds(workers: int, n_cases: int, duration: float) -> float:
    """Wall seconds of a fresh sweep of ``n_cases`` paper runs of ``duration`` s on ``workers``."""
    from passivebot.sweep import build_cases, parse_param, run_sweep

    data = scenario_with_robots(2, duration=duration).model_dump(mode="json")
    speeds = ",".join(f"{0.2 + 0.3 * i / max(1, n_cases - 1):.4f}" for i in range(n_cases))
    cases = build_cases(data, [parse_param(f"human.speed={speeds}")], ["distributed"])
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = run_sweep(data, cases, out, workers=workers, parquet=False)
        wall = time.perf_counter() - t0
    if summary.failed:
        raise RuntimeError(f"sweep bench: {summary.failed} cases failed")
    return wall


def run(tiny: bool = False) -> dict[str, float]:
    n_cases, duration = (2, 0.1) if tiny else (8, 4.0)
    t1 = sweep_seconds(1, n_cases, duration)
    t2 = sweep_seconds(2, n_cases, duration)
    return {"sweep_1_worker_s": t1, "sweep_2_workers_s": t2, "sweep_parallel_efficiency": t1 / (2.0 * t2)}
