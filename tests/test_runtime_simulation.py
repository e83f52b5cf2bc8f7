"""The shared loop (:class:`passivebot.sim.Simulation`) as the plant process drives it."""

from __future__ import annotations

import numpy as np
import pytest

from passivebot.control import ControlOutput, make_controller
from passivebot.result import ARRAY_FIELDS
from passivebot.scenario import load_scenario
from passivebot.sim import Simulation, simulate

SCEN = load_scenario("paper").with_overrides({"dt": 0.01, "control_period": 0.02, "record_rate": 50.0, "duration": 0.5})


def constant(n_wheels: int, value: float) -> ControlOutput:
    z = np.zeros(2)
    return ControlOutput(np.full(n_wheels, value), z, z, z, True)


def test_the_protocol_is_enforced_with_clear_errors() -> None:
    sim = Simulation(SCEN)
    with pytest.raises(RuntimeError, match=r"^apply: call observations\(\) first at this control step$"):
        sim.apply([constant(3, 0.0)] * 2)
    with pytest.raises(
        RuntimeError, match=r"^advance: a control step is due; call observations\(\) and apply\(\) first$"
    ):
        sim.advance()
    sim.observations()
    with pytest.raises(ValueError, match=r"^outputs: must hold one ControlOutput per robot \(2\), got 1$"):
        sim.apply([constant(3, 0.0)])
    sim.apply([constant(3, 0.0)] * 2)
    sim.advance()
    assert not sim.control_due  # control every 2 plant steps
    with pytest.raises(RuntimeError, match=r"^observations: no control step is due at plant step 1$"):
        sim.observations()
    with pytest.raises(RuntimeError, match=r"^finish: the run is not done; keep calling advance\(\)$"):
        sim.finish()
    with pytest.raises(ValueError, match="^controller: must be one of"):
        Simulation(SCEN, "nope")


def test_commands_are_held_between_control_steps_and_recorded_as_applied() -> None:
    sim = Simulation(SCEN)
    values = []
    while not sim.done:
        if sim.control_due:
            sim.observations()
            v = 0.1 * (sim.control_step % 5)
            values.append(v)
            sim.apply([constant(3, v), constant(3, 2 * v)])
        sim.advance()
    r = sim.finish()
    assert r.control_feasible.shape == (len(values), 2)
    # Recorded every plant step (50 Hz at dt 0.01 is every 2nd step = every control step here).
    idx = np.rint(r.t / SCEN.control_period).astype(int)
    np.testing.assert_array_equal(r.brake_commands[:, 0, :], np.repeat(np.array(values)[idx][:, None], 3, axis=1))
    np.testing.assert_array_equal(r.brake_commands[:, 1, :], 2 * r.brake_commands[:, 0, :])
    assert r.t[-1] == pytest.approx(SCEN.duration)


def test_driving_the_loop_by_hand_with_the_controllers_equals_simulate() -> None:
    sim = Simulation(SCEN)
    ctrls = [make_controller(sim.controller, sim.plan, k) for k in range(sim.n_robots)]
    for c in ctrls:
        c.reset()
    while not sim.done:
        if sim.control_due:
            obs = sim.observations()
            # In reverse robot order: each controller depends on its own observation only.
            outs = {k: ctrls[k].step(obs[k]) for k in reversed(range(sim.n_robots))}
            sim.apply([outs[k] for k in range(sim.n_robots)])
        sim.advance()
    a, b = sim.finish(), simulate(SCEN, compiled=False)  # the Python loop over Simulation
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    assert a.metrics == b.metrics
    with pytest.raises(RuntimeError, match="^advance: the run is done$"):
        sim.advance()
