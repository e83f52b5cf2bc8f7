"""Run every benchmark in bench/ and print one table (python -m bench [--json] [--tiny]).

Each figure that can be is a ratio against a reference measured in the same run (daqp, a 1 ms
period, MuJoCo, one worker); the table prints it beside its target, with the machine and the
versions. ``--json`` prints the same figures as one JSON object.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The bench modules import each other as top-level modules (python -m bench or an import of
# bench.__main__ from the CLI).
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

BENCHES = ["bench_allocation", "bench_control", "bench_loop", "bench_sweep"]

#: Figure -> (comparison, target) from the issue; "<=" means lower is better.
TARGETS: dict[str, tuple[str, float]] = {
    "allocation_speedup_vs_daqp": (">=", 3.0),
    "allocation_batch_speedup_vs_daqp": (">=", 30.0),
    "allocation_max_error": ("<=", 1e-9),
    "control_step_fraction_of_period": ("<=", 0.02),
    "control_step_fraction_of_period_n16": ("<=", 0.10),
    "step_ratio_vs_mujoco": ("<=", 0.5),
    "realtime_factor_paper": (">=", 1000.0),
    "scaling_exponent": ("<=", 1.2),
    "sweep_parallel_efficiency": (">=", 0.9),
    "peak_rss_mb_1h": ("<=", 300.0),
}


def collect(tiny: bool = False, benches: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmarks; ``{"machine": ..., "figures": {name: float}}``."""
    from common import machine

    figures: dict[str, float] = {}
    for name in benches or BENCHES:
        mod = importlib.import_module(name)
        figures.update({k: float(v) for k, v in mod.run(tiny=tiny).items()})
    return {"machine": machine(), "tiny": tiny, "figures": figures}


def met(name: str, value: float) -> bool | None:
    """Whether ``value`` meets the target of figure ``name`` (None: no target)."""
    if name not in TARGETS:
        return None
    op, target = TARGETS[name]
    return bool(value >= target) if op == ">=" else bool(value <= target)


def format_report(report: dict[str, Any]) -> str:
    """The table: figures with targets first, then the supporting measurements."""
    m = report["machine"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores, {m['platform']}",
        "versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()),
    ]
    if report.get("tiny"):
        lines.append("TINY sizes: a smoke run, the figures are not meaningful")
    figs = report["figures"]
    lines.append(f"{'figure':40s} {'value':>12s} {'target':>10s}  met")
    for key in [k for k in TARGETS if k in figs] + [k for k in figs if k not in TARGETS]:
        v = figs[key]
        ok = met(key, v)
        tgt = f"{TARGETS[key][0]} {TARGETS[key][1]:g}" if key in TARGETS else ""
        mark = "" if ok is None else ("yes" if ok else "NO")
        val = f"{v:12.4g}" if math.isfinite(v) else f"{v!s:>12s}"
        lines.append(f"{key:40s} {val} {tgt:>10s}  {mark}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    parser.add_argument("--tiny", action="store_true", help="tiny sizes (smoke run)")
    parser.add_argument("--only", default=None, help="comma-separated bench modules (default: all)")
    args = parser.parse_args()
    report = collect(tiny=args.tiny, benches=args.only.split(",") if args.only else None)
    print(json.dumps(report["figures"]) if args.json else format_report(report))


if __name__ == "__main__":
    main()
