"""Shared pieces of the benchmarks: the machine, the versions, a CPU-time timer, scenarios with n robots."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

# Tiny dense matrices: a multithreaded BLAS only adds overhead (and thrashes on a busy
# machine). Must be set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np


def machine() -> dict[str, Any]:
    """CPU model, core count and the versions of what the figures depend on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    from importlib.metadata import PackageNotFoundError, version

    for dist in ("scipy", "daqp", "mujoco", "numba", "dask", "pyarrow", "passivebot"):
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            versions[dist] = "-"
    return {"cpu": cpu, "cores": os.cpu_count() or 1, "platform": platform.platform(), "versions": versions}


def best_time(fn: Callable[[], object], repeat: int, *, clock: Callable[[], float] = time.perf_counter) -> float:
    """Best of ``repeat`` timings of ``fn()`` in seconds (the least disturbed run)."""
    best = math.inf
    for _ in range(max(1, repeat)):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def scenario_with_robots(n: int, **overrides: Any) -> Any:
    """The paper scenario with ``n`` robots on an ellipse under the object (n = 2: the paper's own)."""
    from passivebot.scenario import load_scenario

    sc = load_scenario("paper")
    ov: dict[str, Any] = dict(overrides)
    if n != 2:
        ang = [2 * math.pi * i / n + 0.5 * math.pi for i in range(n)]
        ov["robots"] = [{"attachment": [0.5 * math.cos(a), 0.25 * math.sin(a)]} for a in ang]
    return sc.with_overrides(ov) if ov else sc


def child_json(code: str, *args: object) -> dict[str, Any]:
    """Run ``python -c code args...`` in a fresh process (one-thread BLAS/OpenMP, like the
    Makefile) and return the JSON object on the last line of its output."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env, check=True
    )
    d: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return d
