"""Compare `distributed` and ours (`capacity`) on the paper scenario and five one-field variants.

Prints a Markdown table (for the README): for each arrangement (side by side, inline) and each
variant, the rms orientation error and the human work of both controllers. The variants change
one field each: the human's speed, the initial heading or lateral offset, or no initial offset.
They check that the comparison of the nominal runs is not an accident of one initial condition.

Usage::

    python tools/controller_variants.py            # the scenarios' own steps (~4 min on 2 cores)
    python tools/controller_variants.py --jobs 1
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny dense steps: threads only cost

#: (label, scenario overrides).
VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("nominal", {}),
    ("human speed 0.25 m/s", {"human.speed": 0.25}),
    ("human speed 0.35 m/s", {"human.speed": 0.35}),
    ("initial heading −5°", {"initial_offset.heading_deg": -5.0}),
    ("initial offset −5 cm", {"initial_offset.position": [0.0, -0.05]}),
    ("no initial offset", {"initial_offset.heading_deg": 0.0, "initial_offset.position": [0.0, 0.0]}),
)
SCENARIOS = ("paper", "paper-inline")
CONTROLLERS = ("distributed", "capacity")


def _run(job: tuple[str, str, str, dict[str, Any]]) -> tuple[str, str, str, dict[str, Any]]:
    scenario_name, label, controller, overrides = job
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    scenario = load_scenario(scenario_name)
    if overrides:
        scenario = scenario.with_overrides(overrides)
    return scenario_name, label, controller, simulate(scenario, controller).metrics


def table(rows: Sequence[tuple[str, str, str, dict[str, Any]]]) -> str:
    """The Markdown table: ``distributed → ours`` per variant and arrangement, the better in bold."""
    got = {(s, label, c): m for s, label, c, m in rows}

    def cell(scenario: str, label: str) -> str:
        d, o = got[(scenario, label, "distributed")], got[(scenario, label, "capacity")]
        oe_d, oe_o = d["rms_orientation_error_deg"], o["rms_orientation_error_deg"]
        w_d, w_o = d["human_work_J"], o["human_work_J"]
        oe = f"**{oe_o:.2f}**" if oe_o < oe_d else f"{oe_o:.2f}"
        w = f"**{w_o:.2f}**" if w_o < w_d else f"{w_o:.2f}"
        return f"{oe_d:.2f} / {w_d:.2f} → {oe} / {w}"

    lines = ["| variant | side by side | inline |", "| --- | --- | --- |"]
    for label, _ in VARIANTS:
        lines.append(f"| {label} | {cell('paper', label)} | {cell('paper-inline', label)} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Run every job (in parallel) and print the table."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs")
    args = parser.parse_args(argv)
    work = [(s, label, c, o) for s in SCENARIOS for label, o in VARIANTS for c in CONTROLLERS]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(_run, work))
    else:
        rows = [_run(j) for j in work]
    print("rms orientation error (°) / human work (J), distributed → ours (capacity); ours in bold where better.\n")
    print(table(rows))


if __name__ == "__main__":
    main()
