"""Physics of the time-stepped plant: closed forms, holding, conservation, energy, passivity."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.optimize import linprog

from passivebot.plant import Plant, PlantParams, PlantState, RobotParams

TAU_MAX = 5.6


def assert_brakes_passive(state: PlantState) -> None:
    """Eq. 1 on the applied torques: tau phi_dot <= 0 (post-step speed) and |tau| <= c."""
    assert np.all(state.torques * state.wheel_speeds <= 1e-12), "a brake pushed"
    assert np.all(np.abs(state.torques) <= state.brake_levels * (1 + 1e-12)), "torque above its level"


def _lone_prp(dt: float) -> Plant:
    return Plant(PlantParams(robots=(RobotParams(),), attachments=((0.0, 0.0),), handles=((0.0, 0.0),), dt=dt))


def _run(
    plant: Plant,
    state: PlantState,
    steps: int,
    commands: Callable[[float], np.ndarray],
    forces: Callable[[float], np.ndarray] | None = None,
) -> list[PlantState]:
    out = [state]
    for _ in range(steps):
        f = None if forces is None else forces(state.t)
        state = plant.step(state, commands(state.t), f)
        assert_brakes_passive(state)
        out.append(state)
    return out


# ---------------------------------------------------------------- closed forms
@pytest.mark.parametrize("h", [2e-3, 1e-3, 5e-4, 2.5e-4])
def test_lone_prp_decelerates_at_3c_over_rm_and_stops(h: float) -> None:
    c, v0 = 1.0, 0.75
    plant = _lone_prp(h)
    m, r = plant.params.total_mass, 0.05
    a = 3 * c / (r * m)  # (2c, c, c) on wheels at 90°, 210°, 330°: zero moment, force -3c/r along x
    t_stop = v0 / a  # 0.4 s, a whole number of steps for every h here
    states = _run(plant, plant.reset(v0=[v0, 0, 0, 0]), round(t_stop / h) + 50, lambda t: np.array([[2 * c, c, c]]))
    vx = np.array([s.v[0] for s in states])
    moving = vx[1:] > 0
    np.testing.assert_allclose((vx[:-1] - vx[1:])[moving] / h, a, rtol=1e-9)
    assert np.abs(np.array([s.v[1:] for s in states])).max() < 1e-12
    assert np.all(vx[-50:] == 0.0)  # stopped and held
    stop_step = int(np.argmax(vx == 0.0))
    assert abs(stop_step * h - t_stop) <= h * (1 + 1e-9)
    # Semi-implicit Euler stops v0 h / 2 short of v0² r m / (6c) (exactly, for t_stop / h whole).
    d_exact = v0**2 * r * m / (6 * c)
    err = d_exact - states[-1].q[0]
    assert err == pytest.approx(v0 * h / 2, rel=1e-6)


def test_stopping_distance_error_halves_with_the_step() -> None:
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        plant = _lone_prp(h)
        d_exact = 0.75**2 * 0.05 * plant.params.total_mass / 6
        s = _run(plant, plant.reset(v0=[0.75, 0, 0, 0]), round(0.4 / h) + 5, lambda t: np.array([[2.0, 1, 1]]))[-1]
        errs.append(d_exact - s.q[0])
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=1e-4)
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=1e-4)


def _holding_limit(direction: np.ndarray) -> float:
    """Largest push along ``direction`` the brakes of a lone PRP at rest can resist (LP)."""
    from passivebot.kinematics import OmniRobot

    jw = OmniRobot().wheel_jacobian
    # Variables (tau_1..3, F): maximise F s.t. J_w^T tau + (F d, 0) = 0, |tau_i| <= tau_max.
    A_eq = np.hstack([jw.T, np.array([[direction[0]], [direction[1]], [0.0]])])
    res = linprog(
        c=[0, 0, 0, -1],
        A_eq=A_eq,
        b_eq=np.zeros(3),
        bounds=[(-TAU_MAX, TAU_MAX)] * 3 + [(0, None)],
        method="highs",
    )
    assert res.status == 0
    return float(-res.fun)


def test_holding_limit_along_x_is_three_halves_tau_max_over_r() -> None:
    # Pattern (2c, -c, -c) at the limit c = tau_max / 2: 3 tau_max / (2 r) = 168 N.
    assert _holding_limit(np.array([1.0, 0.0])) == pytest.approx(1.5 * TAU_MAX / 0.05, rel=1e-9)


@pytest.mark.parametrize("angle", [0.0, math.radians(50.0)])
def test_brakes_hold_below_the_limit_and_give_way_above_it(angle: float) -> None:
    d = np.array([math.cos(angle), math.sin(angle)])
    limit = _holding_limit(d)
    plant = _lone_prp(1e-3)
    full = np.full((1, 3), TAU_MAX)
    s0 = plant.reset()
    held = _run(plant, s0, 10_000, lambda t: full, lambda t: (0.99 * limit * d)[None, :])[-1]
    assert np.linalg.norm(held.q[:2]) < 1e-9  # 10 s
    assert held.brake_dissipation == pytest.approx(0.0, abs=1e-12)
    pushed = _run(plant, s0, 200, lambda t: full, lambda t: (1.05 * limit * d)[None, :])[-1]
    disp = pushed.q[:2]
    assert np.linalg.norm(disp) > 1e-4  # motion has started within 0.2 s
    assert disp @ d > 0.9 * np.linalg.norm(disp)  # and in the direction of the push


# ---------------------------------------------------------------- conservation
def _free_run(h: float, T: float = 1.0) -> tuple[Plant, list[PlantState]]:
    # n = 2, no wheel inertia, no losses; attachments off-centre so that M depends on theta.
    robots = (RobotParams(mass=12.0), RobotParams(mass=18.0, inertia=0.4))
    plant = Plant(PlantParams(robots=robots, attachments=((-0.6, 0.1), (0.9, -0.3)), dt=h))
    s0 = plant.reset(q0=[0.1, -0.2, 0.3, 0.0, 1.0], v0=[0.4, -0.2, 1.5, 0.5, -0.8])
    return plant, _run(plant, s0, round(T / h), lambda t: np.zeros((2, 3)))


def test_released_plant_conserves_momentum_and_energy_to_first_order() -> None:
    drift = []
    for h in (1e-3, 5e-4):
        plant, states = _free_run(h)
        P0, L0 = plant.momentum(states[0])
        K0 = plant.kinetic_energy(states[0])
        dP = max(float(np.linalg.norm(plant.momentum(s)[0] - P0)) for s in states)
        dL = max(abs(plant.momentum(s)[1] - L0) for s in states)
        dK = max(abs(plant.kinetic_energy(s) - K0) for s in states)
        # Measured at 1 ms over 1 s: dP / P0 = 6.8e-4, dL / L0 = 1.5e-4, dK / K0 = 8.4e-5.
        assert dP / np.linalg.norm(P0) < 1e-3 * h / 1e-3
        assert dL / abs(L0) < 3e-4 * h / 1e-3
        assert dK / K0 < 2e-4 * h / 1e-3
        drift.append((dP, dL, dK))
        # Free joints pass no moment: with no wheel inertia each robot's yaw rate is constant.
        np.testing.assert_allclose([s.v[3:] for s in states], [[0.5, -0.8]] * len(states), atol=1e-12)
        assert all(s.dissipation == 0.0 and s.human_work == 0.0 for s in states)
    np.testing.assert_allclose(np.divide(drift[0], drift[1]), 2.0, rtol=0.1)  # first order


# ---------------------------------------------------------------- energy
def _lossy_params(h: float) -> PlantParams:
    robots = (RobotParams(rolling_resistance=0.01, joint_friction=0.05), RobotParams(wheel_inertia=1e-3))
    return PlantParams(robots=robots, dt=h)


def _commands(t: float) -> np.ndarray:
    return np.array([[1.0, 0.5, 2.0], [0.2, 1.5, 0.8]]) * (1 + math.sin(3 * t))


def _forces(t: float) -> np.ndarray:
    return np.array([[40 * math.cos(1.3 * t), 25 * math.sin(2 * t)]])


def _energy_run(h: float, T: float = 1.0) -> tuple[float, float, float]:
    """Max |balance residual|, max (T - T0 - work), and the work done, over a stick-slip run."""
    plant = Plant(_lossy_params(h))
    s = s0 = plant.reset(v0=[0.3, 0.1, 0.4, 0.5, -0.3])
    K0 = plant.kinetic_energy(s0)
    res, gain = 0.0, -math.inf
    for _ in range(round(T / h)):
        s, out = plant.step_detailed(s, _commands(s.t + h / 2), _forces(s.t + h / 2))
        assert_brakes_passive(s)
        assert out.metric_energy_post <= out.metric_energy_free * (1 + 1e-12)  # the brake step
        res = max(res, abs(plant.energy_balance(s, s0)))
        gain = max(gain, plant.kinetic_energy(s) - K0 - s.human_work)
    return res, gain, s.dissipation


def test_energy_balance_closes_to_first_order_in_h() -> None:
    # eps(h) = 20 J/s x h: the scheme's numerical dissipation ½||Δv||²_M per step is O(h²).
    residuals = []
    for h in (2e-3, 1e-3, 5e-4, 2.5e-4):
        eps = 20.0 * h
        res, gain, dissipated = _energy_run(h)
        assert dissipated > 1.0  # the brakes and losses really work in this run
        assert res <= eps
        assert gain <= eps  # never more kinetic energy than the human put in
        residuals.append(res)
    ratios = np.array(residuals[:-1]) / np.array(residuals[1:])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.15)


# ---------------------------------------------------------------- brake dynamics
def test_brake_lag_is_first_order_and_failures_override_commands() -> None:
    from passivebot.plant import BrakeFailure

    tc, h = 0.05, 1e-3
    failures = (
        BrakeFailure(robot=0, wheel=1, mode="stuck_zero"),
        BrakeFailure(robot=1, wheel=2, mode="stuck_value", value=3.0, start_time=0.01),
    )
    plant = Plant(PlantParams(dt=h, brake_time_constant=tc, brake_failures=failures))
    states = _run(plant, plant.reset(), 100, lambda t: np.full((2, 3), 4.0))
    levels = np.array([s.brake_levels for s in states[1:]])
    t = np.arange(1, 101) * h
    np.testing.assert_allclose(levels[:, 0, 0], 4.0 * (1 - np.exp(-t / tc)), rtol=1e-12)
    np.testing.assert_array_equal(levels[:, 0, 1], 0.0)
    assert np.all(levels[10:, 1, 2] == 3.0)  # from t = 0.01 s on
    np.testing.assert_allclose(levels[:10, 1, 2], 4.0 * (1 - np.exp(-t[:10] / tc)), rtol=1e-12)
