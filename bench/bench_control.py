"""One robot's control step (distributed and ours, n = 2 and 16) as a fraction of a 1 ms period.

Observations are recorded from a closed-loop run of the paper scenario (ours: the capacity
controller), then each controller steps through them; the figure is the CPU time per robot per
control step divided by 1 ms.
"""

from __future__ import annotations

import time

from common import best_time, scenario_with_robots

PERIOD = 1e-3
CONTROLLERS = ("distributed", "capacity")


def _record(n: int, control_steps: int, name: str, **overrides: object) -> tuple[object, list[tuple[object, ...]]]:
    """The plan and ``control_steps`` control steps' observations of a closed-loop run of ``name``
    (``overrides`` of the scenario as :meth:`Scenario.with_overrides`; tests/test_fast_control.py)."""
    from passivebot.control import make_controller
    from passivebot.sim import Simulation

    sim = Simulation(scenario_with_robots(n, duration=60.0, **overrides), name)
    ctrls = [make_controller(name, sim.plan, j) for j in range(sim.n_robots)]
    for c in ctrls:
        c.reset()
    record = []
    while len(record) < control_steps and not sim.done:
        if sim.control_due:
            obs = sim.observations()
            record.append(obs)
            sim.apply([c.step(o) for c, o in zip(ctrls, obs, strict=True)])
        sim.advance()
    return sim.plan, record


def step_seconds(n: int, name: str, control_steps: int, repeat: int) -> float:
    """CPU seconds of one robot's ``step`` (mean over the recorded observations, best of ``repeat``)."""
    from passivebot.control import make_controller

    plan, record = _record(n, control_steps, name)

    def run() -> None:
        ctrls = [make_controller(name, plan, j) for j in range(n)]
        for c in ctrls:
            c.reset()
        for obs in record:
            for c, o in zip(ctrls, obs, strict=True):
                c.step(o)

    return best_time(run, repeat, clock=time.process_time) / (len(record) * n)


def run(tiny: bool = False) -> dict[str, float]:
    steps, repeat = (20, 1) if tiny else (400, 3)
    out: dict[str, float] = {}
    for n, suffix in ((2, ""), (16, "_n16")):
        fractions = []
        for name in CONTROLLERS:
            f = step_seconds(n, name, steps, repeat) / PERIOD
            out[f"control_step_fraction_{name}{suffix}"] = f
            fractions.append(f)
        out[f"control_step_fraction_of_period{suffix}"] = max(fractions)
    return out
