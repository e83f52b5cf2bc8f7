"""The regularised-friction ODE: its own energy balance, and agreement with the time stepper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.plant import Plant, PlantParams, RobotParams, simulate_regularised

PARAMS = PlantParams(handles=((-0.8, 0.1),))


def _levels(t: float) -> np.ndarray:
    return np.array([[0.3, 0.2, 0.25], [0.1, 0.35, 0.2]]) * (1.0 + 0.8 * math.sin(2.0 * t))


def _force(t: float) -> np.ndarray:
    return np.array([[30 * math.sin(3.0 * t) + 10, 15 * math.cos(2.3 * t)]])


def _stepped(h: float, T: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Time-stepped trajectory (times, q) and the fraction of wheel-steps spent stuck."""
    pp = PlantParams(robots=PARAMS.robots, attachments=PARAMS.attachments, handles=PARAMS.handles, dt=h)
    plant = Plant(pp)
    s = plant.reset()
    ts, qs, stuck = [0.0], [s.q], 0
    for _ in range(round(T / h)):
        # Inputs held over the step at their value at its start, as a sampled controller does.
        s = plant.step(s, _levels(s.t), _force(s.t))
        assert np.all(s.torques * s.wheel_speeds <= 1e-12)
        stuck += int(np.sum(np.abs(s.wheel_speeds) < 1e-9))  # held: zero to rounding
        ts.append(s.t)
        qs.append(s.q)
    return np.array(ts), np.array(qs), stuck / (len(ts) - 1) / 6


def test_stepper_and_regularised_ode_agree_on_a_stick_slip_run() -> None:
    # Errors relative to each coordinate's range; (h, eps) shrink together.
    T = 2.0
    errors = []
    for h, eps in ((1e-3, 3e-2), (5e-4, 1e-2)):
        ts, qs, stuck = _stepped(h, T)
        assert 0.3 < stuck < 0.7  # stick-slip heavy: wheels stick and slip all along
        sol = simulate_regularised(
            PARAMS, T, brake_levels=_levels, human_forces=_force, eps=eps, t_eval=ts, rtol=1e-7, atol=1e-9
        )
        scale = np.abs(qs).max(axis=0)
        errors.append(np.abs(sol.q - qs).max(axis=0) / scale)
    assert np.all(errors[1] < 0.01)
    assert np.all(errors[1] < errors[0])


def test_regularised_ode_balances_its_energy() -> None:
    # Rolling and joint losses and wheel inertia on: T - T0 + dissipation = work to solver tolerance.
    robots = (RobotParams(rolling_resistance=0.02, joint_friction=0.1, wheel_inertia=1e-3), RobotParams())
    p = PlantParams(robots=robots, handles=((-0.8, 0.1),))
    sol = simulate_regularised(
        p,
        1.0,
        v0=[0.3, 0.0, 0.5, 0.2, -0.4],
        brake_levels=_levels,
        human_forces=_force,
        eps=1e-2,
        rtol=1e-9,
        atol=1e-11,
    )
    residual = sol.kinetic_energy - sol.kinetic_energy[0] + sol.dissipation - sol.human_work
    assert sol.dissipation[-1] > 0.1
    assert np.abs(residual).max() < 1e-6 * (sol.dissipation[-1] + sol.kinetic_energy[0])


def test_regularised_ode_without_forces_conserves_energy_and_momentum() -> None:
    p = PlantParams(attachments=((-0.6, 0.1), (0.9, -0.3)))
    sol = simulate_regularised(p, 1.0, v0=[0.4, -0.2, 1.5, 0.5, -0.8], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.kinetic_energy, sol.kinetic_energy[0], rtol=1e-7)
    plant = Plant(p)
    P0, L0 = plant.model.momentum(sol.q[0], sol.v[0])
    P1, L1 = plant.model.momentum(sol.q[-1], sol.v[-1])
    np.testing.assert_allclose(P1, P0, rtol=1e-7)
    assert L1 == pytest.approx(L0, rel=1e-7)


def test_regularised_ode_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"eps: must be > 0, got 0\.0"):
        simulate_regularised(PARAMS, 1.0, eps=0.0)
    with pytest.raises(ValueError, match=r"method: must be 'Radau', 'BDF' or 'LSODA', got 'RK45'"):
        simulate_regularised(PARAMS, 1.0, method="RK45")
    with pytest.raises(ValueError, match=r"brake_levels: must have shape \(2, 3\), got shape \(3,\)"):
        simulate_regularised(PARAMS, 1.0, brake_levels=[1.0, 1.0, 1.0])
