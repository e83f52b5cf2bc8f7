"""Safety limits: the brake-enforced speed limit and the peak-force/deceleration metrics.

Above ``controller.speed_limit`` every braking controller asks, in total, for
``mass * max_deceleration`` against the estimated velocity (:class:`passivebot.control.SpeedLimit`).
A coasting object launched at ``v0`` above the limit must then reach the limit after the
closed-form distance ``(v0² - v_lim²) / (2 a)``: never sooner than at ``a`` plus the rolling
losses (the deceleration is bounded), and not much later (the brakes really give it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.control import SpeedLimit, make_controller
from passivebot.scenario import Scenario, scenario_from_dict
from passivebot.sim import Simulation, simulate

V0, LIMIT, DECEL = 1.0, 0.3, 1.0


def coasting(controller: str, speed_limit: float | None = LIMIT) -> Scenario:
    return scenario_from_dict(
        {
            "robots": [{"attachment": [0.0, 0.25]}, {"attachment": [0.0, -0.25]}],
            "object": {"mass": 20.0, "size": [1.2, 0.6]},
            # No push at all: whatever slows the object is the brakes and the rolling losses.
            "human": {"model": "recorded", "times": [0.0, 10.0], "forces": [[0.0, 0.0], [0.0, 0.0]]},
            "path": {"kind": "line", "length": 20.0},
            "controller": {"name": controller, "speed_limit": speed_limit, "max_deceleration": DECEL},
            "dt": 0.004,
            "control_period": 0.004,
            "record_rate": 50.0,
            "duration": 1.2,
        }
    )


def launch(scenario: Scenario, v0: float = V0) -> tuple[list[float], list[float], list[float]]:
    """Times, distances along x and speeds of the object launched at ``v0`` along the path."""
    sim = Simulation(scenario)
    ctrls = [make_controller(sim.controller, sim.plan, j) for j in range(sim.n_robots)]
    for c in ctrls:
        c.reset()
    q0 = np.array(sim.state.q)
    sim.state = sim.plant.reset(q0=q0, v0=np.r_[v0, 0.0, 0.0, 0.0, 0.0])
    ts, xs, vs = [], [], []
    while True:
        if sim.control_due:
            sim.apply([c.step(o) for c, o in zip(ctrls, sim.observations(), strict=True)])
        sim.advance()
        if sim.done:
            break
        ts.append(sim.t)
        xs.append(float(sim.state.q[0] - q0[0]))
        vs.append(float(np.hypot(*sim.state.v[:2])))
    return ts, xs, vs


def _distance_to(speed: float, xs: list[float], vs: list[float]) -> float:
    i = next(i for i, v in enumerate(vs) if v <= speed)
    return xs[i]


@pytest.fixture(scope="module")
def rolling_deceleration() -> float:
    # Brakes released: the object coasts against the viscous rolling and joint losses only.
    ts, _, vs = launch(coasting("free"))
    return (V0 - vs[49]) / ts[49]


@pytest.mark.parametrize("controller", ["nondistributed", "distributed", "capacity"])
def test_stop_distance_from_the_limit_meets_its_closed_form(controller: str, rolling_deceleration: float) -> None:
    limit = SpeedLimit(speed=LIMIT, deceleration=DECEL, mass=40.0)
    ts, xs, vs = launch(coasting(controller))
    d = _distance_to(LIMIT, xs, vs)
    shortest = limit.stop_distance(V0, DECEL + rolling_deceleration)
    nominal = limit.stop_distance(V0)
    assert nominal == pytest.approx((V0**2 - LIMIT**2) / (2 * DECEL))
    # Bounded deceleration: it cannot stop sooner than at a + rolling (one control step slack).
    assert d >= shortest - V0 * 0.004
    # And the brakes do give it: within 10 % of the closed form at a.
    assert d <= 1.1 * nominal, (d, nominal)
    # Deceleration at every step never above the bound (finite differences of the speed).
    acc = -np.diff(vs) / np.diff(ts)
    assert np.max(acc) <= (DECEL + rolling_deceleration) * 1.05
    # Below the limit the controller tracks again: the speed stays near the limit, never zero.
    assert min(vs[len(vs) // 2 :]) > 0.5 * LIMIT


def test_without_a_limit_the_object_is_not_slowed_like_that(rolling_deceleration: float) -> None:
    ts, _, free = launch(coasting("capacity", speed_limit=None))
    _, _, limited = launch(coasting("capacity"))
    i = next(i for i, t in enumerate(ts) if t >= 0.2)
    # Without the limit the object loses about what rolling takes; with it, a_max t more.
    assert V0 - free[i] < (rolling_deceleration + 0.2 * DECEL) * ts[i]
    assert limited[i] < free[i] - 0.7 * DECEL * ts[i]


def test_speed_limit_force_and_closed_form() -> None:
    limit = SpeedLimit(speed=0.5, deceleration=2.0, mass=30.0)
    assert limit.braking_force([0.3, 0.4], 3) is None  # exactly at the limit: no action
    f = limit.braking_force([0.6, 0.8], 3)
    assert f is not None
    np.testing.assert_allclose(f, [-12.0, -16.0])  # 30 kg x 2 m/s^2 / 3 robots, against v
    assert limit.braking_force([math.nan, 0.0], 3) is None
    assert limit.stop_distance(1.5) == pytest.approx((1.5**2 - 0.25) / 4.0)
    assert limit.stop_distance(0.2) == 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"speed": 0.0, "deceleration": 1.0, "mass": 1.0}, "speed"),
        ({"speed": 1.0, "deceleration": -1.0, "mass": 1.0}, "deceleration"),
        ({"speed": 1.0, "deceleration": 1.0, "mass": math.nan}, "mass"),
    ],
)
def test_speed_limit_rejects_bad_values(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=f"^{message}: "):
        SpeedLimit(**kwargs)


def test_scenario_rejects_a_bad_limit() -> None:
    from passivebot.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"controller.speed_limit: must be > 0, got -1.0"):
        coasting("capacity").with_overrides({"controller.speed_limit": -1.0})


def test_metrics_report_peak_human_force_and_brake_deceleration() -> None:
    r = simulate(coasting("capacity").with_overrides({"duration": 0.3}))
    m = r.metrics
    total = np.linalg.norm(r.brake_force.sum(axis=1), axis=-1)
    assert m["peak_brake_deceleration_mps2"] == pytest.approx(float(total.max()) / 40.0)
    assert m["peak_human_force_N"] == 0.0
    # Launched from rest nothing exceeds the limit; the tracking brakes alone stay far below it.
    assert 0.0 <= m["peak_brake_deceleration_mps2"] < DECEL


def test_limited_run_never_brakes_harder_than_the_bound() -> None:
    # Through simulate(): a strong push above the limit; the brake deceleration metric obeys it.
    s = coasting("capacity").with_overrides(
        {
            "human": {"model": "pusher", "speed": 1.0, "gain": 400.0, "max_force": 120.0, "handle": [-0.6, 0.0]},
            "duration": 1.0,
        }
    )
    m = simulate(s).metrics
    assert m["peak_brake_deceleration_mps2"] <= DECEL * (1 + 1e-9) + 0.05  # the PD part below the limit
    assert m["peak_human_force_N"] == pytest.approx(120.0)
