"""simulate(): determinism, completion, energy and passivity in the recorded arrays, errors."""

from __future__ import annotations

import itertools
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from passivebot.result import ARRAY_FIELDS, Result, load_result
from passivebot.scenario import Scenario, load_scenario, scenario_from_dict
from passivebot.sim import FINISH_TOLERANCE, simulate, wrap_angle

# The built-ins step the plant at 1 ms and control at 200 Hz; a full paper run then takes
# ~30 s of CPU. Tests use a 10 ms plant step, 50 Hz control and a brisker human (0.6 m/s), which
# keeps a paper run to ~4 s and changes its metrics by < 1 % (checked against dt = 5 ms).
STEPS = {"dt": 0.01, "control_period": 0.02, "record_rate": 25.0}
FAST = {**STEPS, "human.speed": 0.6}


@cache
def paper_run(controller: str) -> Result:
    return simulate(load_scenario("paper").with_overrides(FAST), controller)


def line_scenario(controller: str = "free", **extra: object) -> Scenario:
    d: dict[str, object] = {
        "robots": [{"attachment": [0.0, 0.25]}, {"attachment": [0.0, -0.25]}],
        "object": {"mass": 20.0, "size": [1.2, 0.6]},
        "human": {"model": "pusher", "handle": [-0.6, 0.0], "speed": 0.3},
        "path": {"kind": "line", "length": 1.0},
        "controller": {"name": controller},
        "duration": 4.0,
        **STEPS,
    }
    d.update(extra)
    return scenario_from_dict(d)


def test_same_seed_gives_identical_arrays() -> None:
    s = load_scenario("paper").with_overrides(
        {**FAST, "duration": 2.0, "sensors.wheel_speed_noise_std": 0.01, "human.noise.std": 2.0}
    )
    a, b = simulate(s), simulate(s)
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    assert a.metrics == b.metrics
    # The noise really is drawn from the seed: another seed changes the run.
    c = simulate(s.with_overrides({"seed": 1}))
    assert not np.array_equal(a.object_pose, c.object_pose)


@pytest.mark.parametrize("controller", ["nondistributed", "distributed"])
def test_paper_scenario_completes(controller: str) -> None:
    r = paper_run(controller)
    m = r.metrics
    assert m["completed"] is True
    length = 3.0 + 0.75 * math.pi
    assert r.progress[-1] >= length - FINISH_TOLERANCE
    assert m["time_to_finish_s"] == r.t[-1]  # the last sample is taken when it finishes
    assert m["time_to_finish_s"] < load_scenario("paper").duration
    # It tracks the path: the initial 5 cm offset is the worst, and it is corrected.
    assert m["max_position_error_m"] < 0.2
    assert r.position_error[-1] < 0.05


@pytest.mark.parametrize("controller", ["nondistributed", "distributed"])
def test_energy_balance_and_brakes_never_push(controller: str) -> None:
    r = paper_run(controller)
    m = r.metrics
    assert m["human_work_J"] > 1.0
    # The stepper's balance closes to O(dt): a small share of the work.
    assert m["energy_balance_error_J"] < 0.02 * m["human_work_J"]
    # Applied torque against the wheel's motion, always (passivity).
    assert m["max_brake_power_W"] <= 1e-9
    assert np.all(np.diff(r.dissipation) >= -1e-12)
    assert np.all(np.abs(r.brake_torques) <= r.max_brake_torque[None, :, None] + 1e-9)
    assert np.all((r.brake_commands >= 0) & (r.brake_commands <= r.max_brake_torque[None, :, None]))


@pytest.mark.parametrize("name", ["paper", "paper-inline", "single", "slalom", "three-robots"])
def test_every_builtin_runs_passively(name: str) -> None:
    r = simulate(load_scenario(name).with_overrides({**STEPS, "duration": 2.0}))
    m = r.metrics
    assert r.controller == load_scenario(name).controller.name
    assert r.robot_pose.shape[1] == len(load_scenario(name).robots)
    assert r.progress[-1] > 0.2  # the human got it moving along the path
    assert m["max_brake_power_W"] <= 1e-9
    assert m["energy_balance_error_J"] < 0.02 * m["human_work_J"]


def test_errors_are_consistent_with_the_poses() -> None:
    r = paper_run("distributed")
    d = r.object_pose[:, :2] - r.desired_pose[:, :2]
    np.testing.assert_allclose(r.position_error, np.hypot(d[:, 0], d[:, 1]), atol=1e-12)
    np.testing.assert_allclose(np.abs(r.lateral_error), r.position_error, atol=1e-9)
    wrapped = np.array([wrap_angle(a) for a in r.object_pose[:, 2] - r.desired_pose[:, 2]])
    np.testing.assert_allclose(r.orientation_error, wrapped, atol=1e-12)
    assert np.all(np.diff(r.progress) > -1e-9)  # it never goes back along the path
    # Initial error = the scenario's offset (0.05 m to the left, 5°).
    assert r.lateral_error[0] == pytest.approx(0.05, abs=1e-12)
    assert r.orientation_error[0] == pytest.approx(math.radians(5.0), abs=1e-12)


def test_distributed_corrects_orientation_better_than_nondistributed() -> None:
    nd, di = paper_run("nondistributed").metrics, paper_run("distributed").metrics
    assert di["rms_orientation_error_deg"] < nd["rms_orientation_error_deg"]


def test_free_run_on_a_line_moves_forward_without_braking() -> None:
    r = simulate(line_scenario("free"))
    assert np.all(r.brake_commands == 0.0)
    assert np.all(r.brake_torques == 0.0)
    assert r.object_pose[-1, 0] > r.object_pose[0, 0] + 0.5
    assert np.all(np.diff(r.object_pose[:, 0]) >= -1e-12)
    # On a straight line along +x the lateral error is y itself.
    inside = (r.progress > 1e-9) & (r.progress < 1.0 - 1e-9)
    np.testing.assert_allclose(r.lateral_error[inside], r.object_pose[inside, 1], atol=1e-12)
    # No brakes: all the work is stored or lost to rolling and joint friction.
    m = r.metrics
    assert m["energy_balance_error_J"] < 0.02 * m["human_work_J"]


def test_errors_are_of_the_recorded_instant_when_recording_faster_than_control() -> None:
    # Record every plant step (100 Hz), control at 50 Hz: on a line along +x the progress is x
    # and the lateral error is y at every sample, not those of the last control step.
    offset = {"position": [0.1, 0.05], "heading_deg": 5.0}
    r = simulate(line_scenario("distributed", record_rate=100.0, duration=2.0, initial_offset=offset))
    assert r.t.size == 201
    assert np.ptp(r.lateral_error) > 1e-3  # the error changes, so the check below has teeth
    np.testing.assert_allclose(r.progress, r.object_pose[:, 0], atol=1e-12)
    np.testing.assert_allclose(r.lateral_error, r.object_pose[:, 1], atol=1e-12)
    # Commands are held between control steps (zero-order hold).
    np.testing.assert_array_equal(r.brake_commands[1::2], r.brake_commands[0:-1:2])
    assert np.any(np.diff(r.brake_commands[::2], axis=0) != 0)


def test_recording_rate_and_duration() -> None:
    r = simulate(line_scenario("free", path={"kind": "line", "length": 20.0}, duration=1.0))
    np.testing.assert_allclose(np.diff(r.t), 0.04, atol=1e-12)
    assert r.t[0] == 0.0
    assert r.t[-1] == pytest.approx(1.0)
    assert r.metrics["completed"] is False
    assert r.metrics["time_to_finish_s"] is None
    # Control at 50 Hz over 1 s: 51 control steps (t = 0 and t = 1 included).
    assert r.control_feasible.shape == (51, 2)
    assert r.path_points.shape == (2001, 2)


def test_progress_callback_is_monotone_and_ends_at_one() -> None:
    seen: list[float] = []
    simulate(line_scenario("free", duration=0.5), progress=seen.append)
    assert seen[0] == 0.0
    assert seen[-1] == 1.0
    assert all(b >= a for a, b in itertools.pairwise(seen))


def test_unknown_controller_is_refused() -> None:
    from passivebot.control import CONTROLLERS

    with pytest.raises(ValueError) as info:
        simulate(line_scenario(), "magic")
    assert str(info.value) == f"controller: must be one of {', '.join(sorted(CONTROLLERS))}, got 'magic'"


def test_simulated_result_survives_save_and_load(tmp_path: Path) -> None:
    r = simulate(line_scenario("distributed", duration=0.5))
    back = load_result(r.save(tmp_path / "run"))
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name), err_msg=name, strict=True)
    assert back.metrics == r.metrics
    assert scenario_from_dict(back.scenario) == line_scenario("distributed", duration=0.5)


@pytest.mark.slow
def test_paper_at_full_resolution_completes_and_distributed_wins() -> None:
    # The built-in as shipped (1 ms plant step, 200 Hz control): ~30 s of CPU per run.
    nd = simulate(load_scenario("paper"), "nondistributed").metrics
    di = simulate(load_scenario("paper"), "distributed").metrics
    assert nd["completed"] and di["completed"]
    assert di["rms_orientation_error_deg"] < nd["rms_orientation_error_deg"]
    for m in (nd, di):
        assert m["max_brake_power_W"] <= 1e-9
        assert m["energy_balance_error_J"] < 0.01 * m["human_work_J"]
