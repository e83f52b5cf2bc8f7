"""Parallel efficiency of a sweep: the same cases on 2 worker processes vs 1 (wall time).

Each sweep runs in a fresh process (``python -c``), through the public ``run_sweep`` with
``workers=1`` and ``workers=2`` (both a process pool, the same code path), as ``passivebot
sweep -j N`` would: both pay the pool's start-up (the fork server importing the simulation and
loading the compiled kernels), and neither inherits it from the other.

The cases: 16 human speeds (0.2 to 0.55 m/s) x 5 durations (150 to 550 s on a 60 m x 40 m
looping path, 196 m long, so the cases differ in length; the faster humans finish the lap in
356 to 560 s, which only shortens those cases) = 80 cases, ~26 600 simulated seconds, 17 s of
work on one core with the compiled closed loop on a quiet minute (0.63 µs a step; 1.36 µs on
loaded ones). The start-up (0.65 to 1 s: numba's import and the kernels' loading in the fork
server) is serial and paid by both sweeps, so it caps the efficiency by itself at
``(S + W) / (2 S + W)`` for start-up ``S`` and work ``W``: the set is sized to keep it near a
twenty-fifth of the work (cap 0.96), as a sweep at scale (thousands of cases) has it far
smaller still. The earlier sets were sized for slower steps: 6 to 15 s on the paper path for
the Python loop's 170 µs step, then 12 cases for a 4 µs step, then 24 (6 speeds x 4
durations to 450 s) for 1.6 µs, then 40 (8 speeds x 5 durations) for 1.36 µs. On the quiet
minutes of 2026-12-15 those 40 were 8.4 s of work against 0.65 s of start-up (cap 0.93),
and full benches gave 0.886, 0.904 and 0.877, the machine's own ceiling 0.96 to 1.0.

The figure is the best of two rounds: each round runs the 1-worker sweep, then the 2-worker
one, and each side's fastest wall time counts (the machines are noisy, and a disturbance of a
few seconds slows one sweep of a round and not the other: on one quiet minute of 2026-12-15
single rounds of the 40 cases gave 0.915 to 0.989, the last one above the cap because its
1-worker sweep had been slowed). The least efficient round is
``sweep_parallel_efficiency_worst_round``.

Supporting figures: ``sweep_startup_s`` (the 1-worker wall time not spent in cases: pool
start-up and the per-case writes) and ``sweep_case_slowdown`` (mean wall time of a case on 2
workers over 1 worker: 1 on an idle machine; above 1 the two workers competed for cores with
each other or with other processes, which no sweep code can win back).

The machine's own ceiling, measured in the same run (:func:`machine_efficiency`): the same
CPU-bound work in one process, then in two processes side by side, with no pool and no sweep
code; the efficiency is the one-process time over the slower of the two (1: the second core
costs the first nothing). ``sweep_machine_efficiency_simulate`` runs plain ``simulate`` calls
(a sweep's cases without the sweep), ``sweep_machine_efficiency_python`` a pure-Python loop
(no passivebot, no numpy: the interpreter alone). On these 2-vCPU VMs both are well under 1
at most moments: a register-only multiply-add chain on the other vCPU, which itself runs at
full speed, slowed ``simulate`` by 1.8x and the Python loop by 1.24x (2026-12-14), as if the
two vCPUs were hyperthreads of one host core. The ceiling moves from minute to minute (0.58
and 0.63 for ``simulate`` within the same hour), so it is no divisor for a sweep measured a
minute earlier; ``sweep_efficiency_at_one_worker_speed`` is the sweep's own efficiency with
each case's time on 2 workers replaced by its time on 1 (the 2-worker wall time less half the
difference of the case-time sums): what the pool, the start-up and the writes alone cost.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from common import child_json

_SWEEP_CHILD = """
import json, sys, tempfile, time
from passivebot.scenario import load_scenario
from passivebot.sweep import build_cases, parse_param, run_sweep
workers, speeds, durations = int(sys.argv[1]), sys.argv[2], sys.argv[3]
loop = {"path": {"kind": "loop", "width": 60.0, "height": 40.0}}
data = load_scenario("paper").with_overrides(loop).model_dump(mode="json")
params = [parse_param(f"human.speed={speeds}"), parse_param(f"duration={durations}")]
cases = build_cases(data, params, ["distributed"])
with tempfile.TemporaryDirectory() as out:
    t0 = time.perf_counter()
    s = run_sweep(data, cases, out, workers=workers, parquet=False)
    wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "failed": s.failed, "case_s": [r["wall_time_s"] for r in s.rows]}))
"""


def sweep_run(workers: int, speeds: str, durations: str) -> dict[str, float]:
    """Wall seconds of a fresh sweep on ``workers`` and the mean wall seconds of its cases."""
    d = child_json(_SWEEP_CHILD, workers, speeds, durations)
    if d["failed"]:
        raise RuntimeError(f"sweep bench: {d['failed']} cases failed")
    cases = d["case_s"]
    return {"wall": float(d["wall"]), "case_sum": float(sum(cases)), "case_mean": float(sum(cases) / len(cases))}


_MACHINE_CHILD = """
import json, sys, time
kind, reps = sys.argv[1], int(sys.argv[2])
if kind == "simulate":
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate
    sc = load_scenario("paper")
    simulate(sc)
    work = lambda: simulate(sc)
else:
    def work():
        s = 0
        for i in range(300000):
            s += i * i % 7
        return s
    work()
print("ready", flush=True)
sys.stdin.readline()
t0 = time.perf_counter()
for _ in range(reps):
    work()
print(json.dumps({"s": time.perf_counter() - t0}), flush=True)
"""


def side_by_side(kind: str, reps: int, copies: int) -> list[float]:
    """Seconds each of ``copies`` fresh processes takes for ``reps`` calls of the work ``kind``,
    all started together once every one has imported and warmed up."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-c", _MACHINE_CHILD, kind, str(reps)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(copies)]
    try:
        for p in procs:
            assert p.stdout is not None
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"sweep bench: the {kind} child did not start")
        for p in procs:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        out = [p.communicate()[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return [float(json.loads(o.strip().splitlines()[-1])["s"]) for o in out]


def machine_efficiency(kind: str, reps: int) -> float:
    """The parallel efficiency this machine gives ``reps`` calls of ``kind`` (module docstring):
    one process alone over the slower of two side by side (the same calls each)."""
    (alone,) = side_by_side(kind, reps, 1)
    return alone / max(side_by_side(kind, reps, 2))


def run(tiny: bool = False, rounds: int = 2) -> dict[str, float]:
    speeds, durations = ("0.3,0.4", "0.1") if tiny else ("0.2:0.55:16", "150:550:5")
    # Rounds of (1 worker, 2 workers), interleaved; each side's best wall time counts, as the
    # best of several calls does in every other figure (module docstring).
    pairs = [(sweep_run(1, speeds, durations), sweep_run(2, speeds, durations)) for _ in range(1 if tiny else rounds)]
    r1 = min((p[0] for p in pairs), key=lambda r: r["wall"])
    r2 = min((p[1] for p in pairs), key=lambda r: r["wall"])
    # About 3 s of work a process (a paper run is ~40 ms, a Python loop ~22 ms), so that a
    # disturbance of a second or two is averaged in, as it is in the sweep's own cases.
    ceiling = machine_efficiency("simulate", 4 if tiny else 80)
    eff = r1["wall"] / (2.0 * r2["wall"])
    wall2_unslowed = r2["wall"] - 0.5 * (r2["case_sum"] - r1["case_sum"])
    return {
        "sweep_1_worker_s": r1["wall"],
        "sweep_2_workers_s": r2["wall"],
        "sweep_parallel_efficiency": eff,
        "sweep_parallel_efficiency_worst_round": min(a["wall"] / (2.0 * b["wall"]) for a, b in pairs),
        "sweep_rounds": float(len(pairs)),
        "sweep_startup_s": max(0.0, r1["wall"] - r1["case_sum"]),
        "sweep_case_slowdown": r2["case_mean"] / r1["case_mean"],
        "sweep_machine_efficiency_simulate": ceiling,
        "sweep_machine_efficiency_python": machine_efficiency("python", 4 if tiny else 140),
        "sweep_efficiency_at_one_worker_speed": r1["wall"] / (2.0 * wall2_unslowed),
    }
