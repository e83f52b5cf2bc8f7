"""Invariants at every plant step of random valid scenarios, and determinism.

Hypothesis draws robot counts, wheel layouts, attachments, masses, paths, humans, controllers,
sensor and brake imperfections (lag, failed brakes) and seeds; each run is short (0.2–0.4 s
simulated at a 2–5 ms plant step). The loop is the one of :func:`passivebot.sim.simulate`
(driven through :class:`passivebot.sim.Simulation`) so every plant state is checked, not only
the recorded samples:

* the brakes never push: ``tau_i phidot_i <= 0`` for every wheel;
* ``|tau_i| <= level_i <= tau_max`` and ``0 <= c_i <= tau_max`` (level = what the brake gives
  after lag and failures; without them level = command);
* the energy balance ``T - T0 + dissipation - work`` is exactly the scheme's own unbooked
  terms (its numerical dissipation and its first-order remainder, both computed from the
  states), to rounding; the kinetic energy never exceeds ``T0 + work`` (no energy is created)
  and every dissipation is non-decreasing;
* every state, torque and force is finite.

A failing case is written as a scenario YAML that replays it (to ``$PASSIVEBOT_FAILCASE_DIR``
or a temporary directory); the assertion message gives its path:
``passivebot run <file>`` replays it.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from passivebot.control import CONTROLLERS, make_controller
from passivebot.result import ARRAY_FIELDS, load_result
from passivebot.scenario import Scenario, load_scenario, scenario_from_dict, scenario_to_yaml
from passivebot.sim import Simulation, simulate

FAILCASE_ENV = "PASSIVEBOT_FAILCASE_DIR"
N_CASES = int(os.environ.get("PASSIVEBOT_INVARIANT_CASES", "250"))

CASES = settings(
    max_examples=N_CASES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# |tau phidot| of a sticking wheel is rounding only. The balance: each step solves
# M(q) (v+ - v) = h (Q - c(q, v) - D v+) + W^T lambda, so, with the work h Q.v+ and the
# dissipations h v+^T D v+ and -lambda.W v+ that the plant books,
#   T(q+, v+) - T(q, v) + booked dissipation - booked work
#     = -1/2 |v+ - v|^2_M(q)  +  1/2 v+^T (M(q+) - M(q)) v+ - h v+^T c(q, v):
# the numerical dissipation N and a remainder R, both first order in h. The balance is checked
# against -N + R exactly (measured: within 1.2e-13 J on 5 J turned over); R itself is not
# bounded here: it is a discretisation error, not a booking one, and its ratio to N depends
# on the case (it was 0.62 N, at every h from 4 to 0.5 ms, for one 28 kg robot on a 5 kg
# object, where an earlier bound of 0.5 N failed; both halve with h).
POWER_TOL = 1e-9
LEVEL_TOL = 1e-9
BALANCE_TOL = 1e-9  # J, plus the same relative to the energy turned over


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def layouts(draw: st.DrawFn) -> dict[str, Any]:
    if draw(st.booleans()):
        angles = [90.0, 210.0, 330.0]
    else:
        # Three wheels at least 40° apart on the circle keep J_w well conditioned.
        base = draw(_floats(0.0, 360.0))
        gaps = [draw(_floats(40.0, 160.0)) for _ in range(2)]
        if 360.0 - sum(gaps) < 40.0:
            gaps = [120.0, 120.0]
        angles = [base, base + gaps[0], base + gaps[0] + gaps[1]]
    return {
        "wheel_angles_deg": angles,
        "wheel_radius": draw(_floats(0.03, 0.1)),
        "wheel_distance": draw(_floats(0.1, 0.3)),
        "max_brake_torque": draw(_floats(1.0, 10.0)),
    }


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    n = draw(st.integers(1, 4))
    length, width = draw(_floats(0.4, 2.5)), draw(_floats(0.3, 1.0))
    layout = draw(layouts())  # one layout shared (the schema wants equal wheel counts)
    robots = [
        {
            "layout": layout,
            "attachment": [draw(_floats(-length / 2, length / 2)), draw(_floats(-width / 2, width / 2))],
            "mass": draw(_floats(2.0, 30.0)),
            "yaw_inertia": draw(_floats(0.05, 1.0)),
            "initial_yaw_deg": draw(_floats(-180.0, 180.0)),
        }
        for _ in range(n)
    ]
    handle = [draw(_floats(-length / 2, length / 2)), draw(_floats(-width / 2, width / 2))]
    model = draw(st.sampled_from(["pusher", "steering", "recorded"]))
    if model == "recorded":
        human: dict[str, Any] = {
            "model": "recorded",
            "handle": handle,
            "times": [0.0, 0.1, 0.2, 0.5],
            "forces": [[draw(_floats(-80.0, 80.0)), draw(_floats(-80.0, 80.0))] for _ in range(4)],
            "frame": draw(st.sampled_from(["world", "object"])),
        }
    else:
        human = {
            "model": model,
            "handle": handle,
            "speed": draw(_floats(0.0, 0.8)),
            "gain": draw(_floats(20.0, 200.0)),
            "max_force": draw(_floats(10.0, 100.0)),
            "noise": {"std": draw(_floats(0.0, 5.0))},
        }
    path = draw(
        st.sampled_from(
            [
                {"kind": "paper"},
                {"kind": "slalom"},
                {"kind": "loop"},
                {"kind": "line", "length": 2.0, "heading_deg": 30.0},
                {"kind": "waypoints", "points": [[0, 0], [1, 0.5], [2, 0]], "corner_radius": 0.3},
            ]
        )
    )
    dt = draw(st.sampled_from([0.004, 0.005]))
    faults = []
    for _ in range(draw(st.integers(0, 2))):
        mode = draw(st.sampled_from(["stuck_zero", "stuck_value"]))
        faults.append(
            {
                "robot": draw(st.integers(0, n - 1)),
                "wheel": draw(st.integers(0, 2)),
                "mode": mode,
                "value": draw(_floats(0.0, layout["max_brake_torque"])) if mode == "stuck_value" else 0.0,
                "at": draw(_floats(0.0, 0.2)),
            }
        )
    data = {
        "name": "invariant-case",
        "robots": robots,
        "object": {"mass": draw(_floats(5.0, 60.0)), "size": [length, width]},
        "human": human,
        "path": path,
        "controller": {
            "name": draw(st.sampled_from(sorted(CONTROLLERS))),
            "kp": draw(_floats(50.0, 400.0)),
            "kd": draw(_floats(0.0, 150.0)),
        },
        "dt": dt,
        "control_period": dt * draw(st.sampled_from([1, 2])),
        "record_rate": 0.25 / dt,  # the checks read every plant state, not the records
        "duration": draw(st.sampled_from([0.2, 0.25])),
        "sensors": {
            "encoder_counts": draw(st.sampled_from([0, 1024, 4096])),
            "wheel_speed_noise_std": draw(_floats(0.0, 0.05)),
            "joint_angle_noise_std": draw(_floats(0.0, 0.01)),
            "odometry_increment_noise_std": draw(_floats(0.0, 1e-4)),
            "odometry_radius_error": draw(_floats(-0.05, 0.05)),
        },
        "brakes": {"lag": draw(st.sampled_from([0.0, 0.01, 0.05])), "faults": faults},
        "seed": draw(st.integers(0, 2**32 - 1)),
        "initial_offset": {"position": [0.0, draw(_floats(-0.1, 0.1))], "heading_deg": draw(_floats(-10.0, 10.0))},
    }
    return scenario_from_dict(data)


def save_failing_case(scenario: Scenario, tag: str) -> Path:
    """Write ``scenario`` as a YAML file that replays the case; returns its path."""
    d = Path(os.environ.get(FAILCASE_ENV) or tempfile.mkdtemp(prefix="passivebot-failcase-"))
    d.mkdir(parents=True, exist_ok=True)
    f = d / f"{tag}-seed{scenario.seed}.yaml"
    f.write_text(scenario_to_yaml(scenario), encoding="utf-8")
    return f


def check_invariants(scenario: Scenario) -> list[str]:
    """Run ``scenario`` step by step; the first violation of each kind, as readable lines."""
    sim = Simulation(scenario)
    controllers = [make_controller(sim.controller, sim.plan, j) for j in range(sim.n_robots)]
    for c in controllers:
        c.reset()
    tau_max = sim.params.max_brake_torques  # (n, k)
    plant, s0 = sim.plant, sim.state
    ke0 = plant.kinetic_energy(s0)
    # The scheme's unbooked terms, summed over the steps (module comment at BALANCE_TOL).
    numerical = remainder = 0.0
    model, h = plant.model, sim.params.dt
    eps = 1e-6
    problems: dict[str, str] = {}
    prev = (s0.brake_dissipation, s0.rolling_dissipation, s0.joint_dissipation)
    while True:
        if sim.control_due:
            sim.apply([c.step(o) for c, o in zip(controllers, sim.observations(), strict=True)])
            cmd = sim.commands
            if not (np.all(np.isfinite(cmd)) and np.all(cmd >= 0) and np.all(cmd <= tau_max + LEVEL_TOL)):
                problems.setdefault("commands", f"t={sim.t:.4f}: command outside [0, tau_max]: {cmd.tolist()}")
        before = sim.state
        sim.advance()
        if sim.done:
            break
        s = sim.state
        q0, v0, q1, v1 = (np.asarray(x) for x in (before.q, before.v, s.q, s.v))
        m0 = model.mass_matrix(q0)
        dv = v1 - v0
        numerical += 0.5 * float(dv @ m0 @ dv)
        c0 = model.velocity_product_terms(q0, v0)
        remainder += 0.5 * float(v1 @ (model.mass_matrix(q1) - m0) @ v1) - h * float(v1 @ c0)
        t = f"t={s.t:.4f}"
        for name in ("q", "v", "torques", "wheel_speeds", "brake_levels", "odometry"):
            if not np.all(np.isfinite(np.asarray(getattr(s, name)))):
                problems.setdefault("finite", f"{t}: {name} not finite")
        power = np.asarray(s.torques) * np.asarray(s.wheel_speeds)
        if np.max(power) > POWER_TOL:
            problems.setdefault("passive", f"{t}: tau*phidot = {np.max(power):.3e} > 0 (a brake pushed)")
        levels = np.asarray(s.brake_levels)
        if np.any(np.abs(s.torques) > levels + LEVEL_TOL) or np.any(levels > tau_max + LEVEL_TOL):
            problems.setdefault("bound", f"{t}: |tau| <= level <= tau_max violated")
        if scenario.brakes.lag == 0 and not scenario.brakes.faults and not np.allclose(levels, sim.commands):
            problems.setdefault("level", f"{t}: ideal brake level differs from the command")
        balance = plant.energy_balance(s, s0)
        bound = BALANCE_TOL * (1.0 + abs(s.human_work) + s.dissipation)
        if abs(balance + numerical - remainder) > bound:
            problems.setdefault(
                "balance",
                f"{t}: energy balance {balance:.3e} J, against the scheme's -{numerical:.3e} + {remainder:.3e} J:"
                f" beyond {bound:.3e} J",
            )
        if plant.kinetic_energy(s) > ke0 + s.human_work + eps:
            problems.setdefault("created", f"{t}: kinetic energy above T0 + human work (energy created)")
        now = (s.brake_dissipation, s.rolling_dissipation, s.joint_dissipation)
        if any(b < a - 1e-9 for a, b in zip(prev, now, strict=True)):  # QP rounding only
            problems.setdefault("dissipation", f"{t}: a dissipation decreased {prev} -> {now}")
        prev = now
    return list(problems.values())


@CASES
@given(scenario=scenarios())
def test_invariants_hold_at_every_step(scenario: Scenario) -> None:
    problems = check_invariants(scenario)
    if problems:
        f = save_failing_case(scenario, "invariants")
        pytest.fail(f"replay with `passivebot run {f}`:\n" + "\n".join(problems))


@pytest.mark.slow
@settings(CASES, max_examples=1500)
@given(scenario=scenarios())
def test_invariants_hold_at_every_step_many(scenario: Scenario) -> None:
    problems = check_invariants(scenario)
    if problems:
        f = save_failing_case(scenario, "invariants")
        pytest.fail(f"replay with `passivebot run {f}`:\n" + "\n".join(problems))


def test_a_failing_case_file_replays_the_same_scenario(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAILCASE_ENV, str(tmp_path / "cases"))
    s = load_scenario("paper").with_overrides({"duration": 0.1, "seed": 7})
    f = save_failing_case(s, "demo")
    assert f == tmp_path / "cases" / "demo-seed7.yaml"
    assert load_scenario(f) == s


def test_lagged_and_stuck_brakes_keep_the_invariants(monkeypatch: pytest.MonkeyPatch) -> None:
    s = load_scenario("paper").with_overrides(
        {"duration": 0.3, "dt": 0.005, "control_period": 0.005, "record_rate": 200.0, "brakes.lag": 0.05}
    )
    assert check_invariants(s) == []
    s_fault = s.with_overrides({"brakes.faults": [{"robot": 0, "wheel": 0, "mode": "stuck_value", "value": 5.6}]})
    assert check_invariants(s_fault) == []  # a stuck brake still only resists motion
    # The checker itself can fail: a plant that books 1 J too much is caught.
    from passivebot.plant import Plant

    monkeypatch.setattr(Plant, "energy_balance", lambda self, state, initial: 1.0)
    problems = check_invariants(s)
    assert len(problems) == 1 and "energy balance 1.000e+00 J" in problems[0]


# --- determinism ----------------------------------------------------------------------------


@settings(CASES, max_examples=6)
@given(scenario=scenarios())
def test_same_scenario_and_seed_give_identical_results_also_after_save_and_load(scenario: Scenario) -> None:
    a, b = simulate(scenario), simulate(scenario)
    with tempfile.TemporaryDirectory() as d:
        a.save(Path(d) / "r")
        c = load_result(Path(d) / "r")
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
        np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name, strict=True)
    assert a.metrics == b.metrics
    assert c.metrics == {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in a.metrics.items()
    }
    assert scenario_from_dict(c.scenario) == scenario
    # Replaying the saved scenario reproduces the run bit for bit.
    d2 = simulate(scenario_from_dict(c.scenario))
    np.testing.assert_array_equal(d2.brake_torques, a.brake_torques, strict=True)


def test_a_different_seed_changes_a_noisy_run() -> None:
    s = load_scenario("paper").with_overrides(
        {"duration": 0.2, "dt": 0.005, "control_period": 0.005, "sensors.wheel_speed_noise_std": 0.05}
    )
    a, b = simulate(s), simulate(s.with_overrides({"seed": 1}))
    assert not np.array_equal(a.brake_commands, b.brake_commands)
