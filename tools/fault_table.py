"""Measure the effect of plant faults on the paper scenario with every controller.

Prints a Markdown table (for the README): one row per fault and controller with the rms
position and heading errors, the human's work and peak force, and the finish time. Faults:
a brake stuck at zero or at a value (robot 0, wheel 0, from the start; undiagnosed, and for
ours also declared in the plan), a noisy wheel encoder, encoder dropout, odometry drift and
brake lag. A second table gives ours with a brake stuck at zero, undiagnosed and diagnosed,
in the other arrangements (``paper-inline``; ``three-robots`` with the fault on the front or
the rear robot).

``--matrix`` prints instead the 24-case table of ours' diagnosed-fault rules (the module
docstring of :mod:`passivebot.control.ours`): wheel 0, 1, 2 of one robot stuck at 0 or at 2 N m
from t = 0, side by side (``paper``, robot 0), one behind the other (``paper-inline``, the front
robot 0), three in a row (``three-robots``, the front robot 0 and the rear robot 2); rms heading
error undiagnosed, diagnosed with ``gated`` (the shipped rule) and with ``--rule`` (default ``integral``).

Usage::

    python tools/fault_table.py            # plant and control at 5 ms (a few minutes on 2 cores)
    python tools/fault_table.py --full     # the scenario's own 1 ms / 5 ms steps (slower)
    python tools/fault_table.py --jobs 1
    python tools/fault_table.py --matrix --jobs 1
    python tools/fault_table.py --matrix --at 5 --jobs 1   # the faults from t = 5 s
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny dense steps: threads only cost

STUCK = {"robot": 0, "wheel": 0, "at": 0.0}

#: (label, scenario overrides). The stuck brakes are undiagnosed unless the label says so.
FAULTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("none", {}),
    ("brake stuck at 0", {"brakes.faults": [{**STUCK, "mode": "stuck_zero", "diagnosed": False}]}),
    ("brake stuck at 0, diagnosed", {"brakes.faults": [{**STUCK, "mode": "stuck_zero", "diagnosed": True}]}),
    ("brake stuck at 2 N m", {"brakes.faults": [{**STUCK, "mode": "stuck_value", "value": 2.0, "diagnosed": False}]}),
    (
        "brake stuck at 2 N m, diagnosed",
        {"brakes.faults": [{**STUCK, "mode": "stuck_value", "value": 2.0, "diagnosed": True}]},
    ),
    ("encoder noise 0.05 rad/s", {"sensors.wheel_speed_noise_std": 0.05}),
    ("encoder dropout 5 %", {"sensors.encoder_dropout": 0.05}),
    (
        "odometry drift (3 % radius, 1e-4 rad/step)",
        {"sensors.odometry_radius_error": 0.03, "sensors.odometry_increment_noise_std": 1e-4},
    ),
    ("brake lag 50 ms", {"brakes.lag": 0.05}),
)

#: (scenario, robot, label) of the second table: wheel 0 stuck at 0 from t = 0, ours only.
ARRANGEMENTS: tuple[tuple[str, int, str], ...] = (
    ("paper-inline", 0, "paper-inline, robot 0 (front)"),
    ("three-robots", 0, "three-robots, robot 0 (front)"),
    ("three-robots", 2, "three-robots, robot 2 (rear)"),
)

CONTROLLERS = ("free", "nondistributed", "distributed", "capacity")
FAST = {"dt": 0.005, "control_period": 0.005, "record_rate": 50.0}


def _run(job: tuple[str, str, dict[str, Any], bool, str]) -> tuple[str, str, dict[str, Any]]:
    label, controller, overrides, full, name = job
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    scenario = load_scenario(name)
    if not full:
        scenario = scenario.with_overrides(FAST)
    if overrides:
        scenario = scenario.with_overrides(overrides)
    return label, controller, simulate(scenario, controller).metrics


def jobs(full: bool) -> list[tuple[str, str, dict[str, Any], bool, str]]:
    """Every (fault, controller) run of the paper scenario; a diagnosed fault matters to ours only."""
    out = []
    for label, overrides in FAULTS:
        for c in CONTROLLERS:
            if "diagnosed" in label and c != "capacity":
                continue
            out.append((label, c, overrides, full, "paper"))
    return out


def arrangement_jobs(full: bool) -> list[tuple[str, str, dict[str, Any], bool, str]]:
    """Ours with robot ``r``'s wheel 0 stuck at 0, undiagnosed and diagnosed, per arrangement."""
    out = []
    for name, robot, label in ARRANGEMENTS:
        for diagnosed in (False, True):
            fault = {"robot": robot, "wheel": 0, "at": 0.0, "mode": "stuck_zero", "diagnosed": diagnosed}
            tag = f"{label}: brake stuck at 0{', diagnosed' if diagnosed else ''}"
            out.append((tag, "capacity", {"brakes.faults": [fault]}, full, name))
    return out


#: (scenario, robot, label) of the 24-case matrix (``--matrix``).
MATRIX: tuple[tuple[str, int, str], ...] = (
    ("paper", 0, "paper"),
    ("paper-inline", 0, "inline"),
    ("three-robots", 0, "three, front"),
    ("three-robots", 2, "three, rear"),
)
#: The stuck modes of the matrix: (label, fault fields).
MATRIX_MODES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("at 0", {"mode": "stuck_zero"}),
    ("2 N m", {"mode": "stuck_value", "value": 2.0}),
)


def _run_rule(job: tuple[str, int, int, dict[str, Any], str | None, bool, float]) -> dict[str, Any]:
    """One matrix run: ``rule`` None is the undiagnosed fault, else ours' ``fault_rule``."""
    name, robot, wheel, mode, rule, full, at = job
    from passivebot.control.ours import CapacityController
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    fault = {"robot": robot, "wheel": wheel, "at": at, "diagnosed": rule is not None, **mode}
    scenario = load_scenario(name)
    if not full:
        scenario = scenario.with_overrides(FAST)
    scenario = scenario.with_overrides({"brakes.faults": [fault]})
    shipped = CapacityController.fault_rule
    try:
        if rule is not None:
            CapacityController.fault_rule = rule
        return simulate(scenario, "capacity").metrics
    finally:
        CapacityController.fault_rule = shipped


def matrix_jobs(
    full: bool, rule: str, at: float = 0.0
) -> list[tuple[str, int, int, dict[str, Any], str | None, bool, float]]:
    """Every matrix case undiagnosed, with ``gated`` (the shipped rule) and with ``rule`` (in
    that order), the fault from time ``at`` (s)."""
    out = []
    for name, robot, _ in MATRIX:
        for _, mode in MATRIX_MODES:
            for wheel in range(3):
                for r in (None, "gated", rule):
                    out.append((name, robot, wheel, mode, r, full, at))
    return out


def matrix_table(metrics: Sequence[dict[str, Any]], rule: str) -> str:
    """The Markdown table of the matrix: rms heading error (°) for wheels 0 / 1 / 2, x = not finished."""

    def cell(ms: Sequence[dict[str, Any]]) -> str:
        return " / ".join(f"{m['rms_orientation_error_deg']:.2f}{'' if m['completed'] else 'x'}" for m in ms)

    lines = [f"| case | undiagnosed | gated | {rule} |", "|---|---|---|---|"]
    it = iter(metrics)
    for _, _, label in MATRIX:
        for mode_label, _ in MATRIX_MODES:
            runs = [[next(it) for _ in range(3)] for _ in range(3)]  # by wheel: (undiagnosed, gated, rule)
            cols = [cell([runs[w][k] for w in range(3)]) for k in range(3)]
            lines.append(f"| {label}, {mode_label} | {cols[0]} | {cols[1]} | {cols[2]} |")
    return "\n".join(lines)


def table(rows: Sequence[tuple[str, str, dict[str, Any]]]) -> str:
    """The Markdown table of the measured metrics."""
    lines = [
        "| fault | controller | rms pos. error (cm) | rms heading error (°) | human work (J) | peak human force (N)"
        " | finish (s) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for label, c, m in rows:
        finish = f"{m['time_to_finish_s']:.1f}" if m["completed"] else "not reached"
        lines.append(
            f"| {label} | {'ours (capacity)' if c == 'capacity' else c} | {100 * m['rms_position_error_m']:.2f}"
            f" | {m['rms_orientation_error_deg']:.2f} | {m['human_work_J']:.1f} | {m['peak_human_force_N']:.1f}"
            f" | {finish} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Run every job (in parallel) and print the table."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--full", action="store_true", help="the scenario's own time steps (slower)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs")
    parser.add_argument("--matrix", action="store_true", help="the 24-case table of the diagnosed-fault rules")
    parser.add_argument("--at", type=float, default=0.0, help="with --matrix: the faults' time, s")
    parser.add_argument("--rule", default="integral", help="with --matrix: the rule compared with gated")
    args = parser.parse_args(argv)
    if args.matrix:
        mjobs = matrix_jobs(args.full, args.rule, args.at)
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as pool:
                metrics = list(pool.map(_run_rule, mjobs))
        else:
            metrics = [_run_rule(j) for j in mjobs]
        steps = "1 ms plant, 5 ms control" if args.full else "5 ms plant and control"
        print(
            f"Diagnosed brake faults from t = {args.at:g} s ({steps}); rms heading error (°), wheels 0 / 1 / 2,"
            " x = not finished.\n"
        )
        print(matrix_table(metrics, args.rule))
        return
    work = jobs(args.full)
    more = arrangement_jobs(args.full)
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(_run, work + more))
    else:
        rows = [_run(j) for j in work + more]
    steps = "1 ms plant, 5 ms control" if args.full else "5 ms plant and control"
    print(f"Paper scenario ({steps}); faults on robot 0, wheel 0 from t = 0.\n")
    print(table(rows[: len(work)]))
    print(f"\nOther arrangements, ours ({steps}); wheel 0 of the robot named, from t = 0.\n")
    print(table(rows[len(work) :]))


if __name__ == "__main__":
    main()
