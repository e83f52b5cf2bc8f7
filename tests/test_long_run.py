"""One simulated hour on a looping path: bounded energy-balance error, no NaN, flat memory.

Slow (``-m slow``): about 15 min of CPU at the 5 ms plant step used here. The run length can
be shortened with ``PASSIVEBOT_LONG_RUN_S`` (e.g. 60) to try it out. The loop is driven
directly (plant, per-robot controllers, steering human), not through ``simulate``, whose
run ends after one lap of a closed path; nothing is recorded but the checkpoints, so memory
must stay flat.
"""

from __future__ import annotations

import math
import os
import resource

import numpy as np
import pytest

from passivebot.control import make_controller
from passivebot.plant import Plant
from passivebot.scenario import build_human, build_path, build_plan, build_plant_params, load_scenario

DURATION = float(os.environ.get("PASSIVEBOT_LONG_RUN_S", "3600"))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


@pytest.mark.slow
def test_one_hour_on_a_loop() -> None:
    s = load_scenario("paper").with_overrides(
        {
            "path": {"kind": "loop", "width": 3.0, "height": 2.0, "corner_radius": 0.6},
            "human": {"model": "steering", "handle": [-0.6, 0.0], "speed": 0.3, "gain": 150.0, "max_force": 60.0},
            "controller.name": "capacity",
            "dt": 0.005,
            "control_period": 0.005,
            "initial_offset": {"position": [0.0, 0.0], "heading_deg": 0.0},
        }
    )
    path = build_path(s)
    plan = build_plan(s, path=path)
    plant = Plant(build_plant_params(s), rng=np.random.default_rng(0))
    human = build_human(s, path)
    human.reset(np.random.default_rng(1))
    p0 = np.asarray(path.point(0.0), dtype=float)
    h0 = float(path.heading(0.0))
    state = s0 = plant.reset(q0=[p0[0], p0[1], h0, h0, h0])
    ctrls = [make_controller("capacity", plan, j) for j in range(plan.n_robots)]
    for c in ctrls:
        c.reset()
    steps = round(DURATION / s.dt)
    checkpoint = max(1, steps // 60)
    numerical = 0.0
    commands = np.zeros((plan.n_robots, 3))
    rows = []
    rss_start = None
    s_hint = None
    laps_s = 0.0
    for i in range(steps):
        if not np.all(np.isfinite(state.q)) or not np.all(np.isfinite(state.v)):
            pytest.fail(f"non-finite state at t={state.t:.1f} s")
        commands = np.array([c.step(o).commands for c, o in zip(ctrls, plant.observe(state), strict=True)])
        f = np.asarray(human.force(state.t, state.q[:3], state.v[:3]), dtype=float).reshape(1, 2)
        new = plant.step(state, commands, f)
        dv = np.asarray(new.v) - np.asarray(state.v)
        numerical += 0.5 * float(dv @ plant.model.mass_matrix(state.q) @ dv)
        state = new
        if i % 200 == 0:  # every second: well under a lap, so the wrap is unambiguous
            s_now = float(path.nearest(state.q[:2], s_hint))
            if s_hint is not None:
                laps_s += (s_now - s_hint + 0.5 * path.length) % path.length - 0.5 * path.length
            s_hint = s_now
        if i % checkpoint == 0 or i == steps - 1:
            balance = plant.energy_balance(state, s0)
            rows.append((state.t, balance, numerical, state.human_work, state.dissipation, _rss_mb()))
            if rss_start is None and i >= steps // 4:
                rss_start = _rss_mb()
    t, bal, num, work, diss, rss = (np.array(c) for c in zip(*rows, strict=True))
    rest = np.abs(bal + num)
    bound = 0.5 * num + 2e-3 * (work + diss) + 1e-6
    print(
        f"\nlong run: {t[-1]:.0f} s simulated, {laps_s / path.length:.1f} laps, human work {work[-1]:.0f} J, "
        f"balance {bal[-1]:.3e} J, numerical {num[-1]:.3e} J, remainder {rest.max():.3e} J "
        f"(max ratio to bound {np.max(rest / bound):.3f}), RSS {rss[0]:.0f} -> {rss[-1]:.0f} MB"
    )
    assert np.all(rest <= bound)
    # The remainder grows no faster than the energy turned over (no drift of the balance).
    assert rest[-1] <= 2.0 * rest[len(rest) // 2] * (work[-1] + diss[-1]) / max(work[len(rest) // 2], 1e-9) + 1e-6
    assert laps_s > 0.15 * t[-1]  # it really kept going round, at over half the wanted 0.3 m/s
    # Memory flat: peak RSS grows by less than 20 MB over the last three quarters of the run.
    assert rss_start is not None and rss[-1] - rss_start < 20.0
    assert math.isfinite(bal[-1])
