"""Scenario schema: exact error messages, built-ins, YAML round trip, overrides, builders."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from passivebot.scenario import (
    Scenario,
    ScenarioError,
    builtin_scenarios,
    initial_object_pose,
    load_scenario,
    scenario_from_dict,
    scenario_to_yaml,
)

BUILTINS = ["paper", "paper-inline", "single", "slalom", "three-robots"]


def base() -> dict[str, Any]:
    """A minimal valid scenario as a plain dict."""
    return {
        "robots": [{"attachment": [0.0, 0.25]}, {"attachment": [0.0, -0.25]}],
        "object": {"mass": 20.0, "size": [1.2, 0.6]},
        "human": {"model": "pusher", "speed": 0.3},
        "path": {"kind": "line", "length": 2.0},
        "controller": {"name": "distributed", "kp": 200.0, "kd": 80.0},
    }


def problems(d: Any) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d)
    assert str(info.value) == "\n".join(info.value.problems)
    assert isinstance(info.value, ValueError)
    return info.value.problems


def edited(path: str, value: Any) -> dict[str, Any]:
    """base() with one key (dotted, [i] for list items) set to value."""
    d = base()
    node: Any = d
    parts = path.replace("]", "").replace("[", ".").split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
    last = parts[-1]
    if last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return d


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("robots[1].mass", -3, "robots[1].mass: must be > 0, got -3"),
        (
            "robots[0].mas",
            1,
            "robots[0].mas: unknown key (valid keys: layout, mass, yaw_inertia, attachment, initial_yaw_deg,"
            " wheel_inertia, rolling_resistance, joint_friction)",
        ),
        ("path.lenght", 1, "path.lenght: unknown key (valid keys: orientation_offset_deg, kind, length, heading_deg)"),
        (
            "brakes.faults",
            [{"robot": 0, "wheel": 0, "mode": "stuck_zero", "when": 1}],
            "brakes.faults[0].when: unknown key (valid keys: robot, wheel, mode, value, at, diagnosed)",
        ),
        ("robots[0].mass", "heavy", "robots[0].mass: must be a number, got 'heavy'"),
        ("robots[0].mass", "12", "robots[0].mass: must be a number, got '12'"),
        ("robots[0].mass", True, "robots[0].mass: must be a number, got true"),
        ("object.mass", float("nan"), "object.mass: must be finite, got nan"),
        ("object.mass", float("inf"), "object.mass: must be finite, got inf"),
        ("human.speed", -0.1, "human.speed: must be >= 0, got -0.1"),
        ("human.direction", "sideways", "human.direction: must be one of 'heading' or 'path', got 'sideways'"),
        ("human.noise.std", -2, "human.noise.std: must be >= 0, got -2"),
        ("human.speed_variation.fraction", 1.0, "human.speed_variation.fraction: must be < 1, got 1.0"),
        ("human.model", "walker", "human.model: must be one of 'pusher', 'steering', 'recorded', got 'walker'"),
        (
            "path.kind",
            "zigzag",
            "path.kind: must be one of 'paper', 'slalom', 'loop', 'line', 'waypoints', got 'zigzag'",
        ),
        ("path.length", 0, "path.length: must be > 0, got 0"),
        ("robots[0].attachment", [1.0], "robots[0].attachment: must have at least 2 items, got [1.0]"),
        ("robots[0].attachment", [1, 2, 3], "robots[0].attachment: must have at most 2 items, got [1, 2, 3]"),
        ("robots[0].attachment", [0.0, float("nan")], "robots[0].attachment[1]: must be finite, got nan"),
        ("robots[0].layout.wheel_radius", -0.05, "robots[0].layout.wheel_radius: must be > 0, got -0.05"),
        ("dt", "fast", "dt: must be a number, got 'fast'"),
        ("seed", 1.5, "seed: must be an integer, got 1.5"),
        ("seed", -1, "seed: must be >= 0, got -1"),
        ("sensors.wheel_speed_noise_std", -1.0, "sensors.wheel_speed_noise_std: must be >= 0, got -1.0"),
        (
            "brakes.faults",
            [{"robot": 0, "wheel": 0, "mode": "melted"}],
            "brakes.faults[0].mode: must be one of 'stuck_zero' or 'stuck_value', got 'melted'",
        ),
        ("robots", [], "robots: must have at least 1 item, got []"),
        ("object", {"mass": 20.0}, "object: give either size [l, w] or inertia, not both or neither"),
        ("controller", [1], "controller: must be a mapping, got [1]"),
    ],
)
def test_one_bad_value_gives_one_exact_message(key: str, value: Any, message: str) -> None:
    assert problems(edited(key, value)) == [message]


def test_missing_required_keys_are_each_named() -> None:
    d = base()
    del d["object"]
    del d["human"]["model"]
    assert problems(d) == ["object: required key is missing", "human.model: required key is missing"]


def test_several_problems_are_all_reported_in_order() -> None:
    d = edited("robots[1].mass", -3)
    d["robots"][0]["yaw_inertia"] = float("nan")
    d["duration"] = -1
    assert problems(d) == [
        "robots[0].yaw_inertia: must be finite, got nan",
        "robots[1].mass: must be > 0, got -3",
        "duration: must be > 0, got -1",
    ]


def test_bad_fault_indices_name_the_fault() -> None:
    d = base()
    d["brakes"] = {
        "faults": [
            {"robot": 2, "wheel": 0, "mode": "stuck_zero"},
            {"robot": 1, "wheel": 3, "mode": "stuck_zero"},
            {"robot": 0, "wheel": 1, "mode": "stuck_value", "value": 9.0},
        ]
    }
    assert problems(d) == [
        "brakes.faults[0].robot: must be < 2 (the number of robots), got 2",
        "brakes.faults[1].wheel: must be < 3 (wheels of robot 1), got 3",
        "brakes.faults[2].value: must be <= max_brake_torque of robot 0 (5.6), got 9.0",
    ]


def test_unknown_controller_lists_the_registered_ones() -> None:
    from passivebot.control import CONTROLLERS

    msg = problems(edited("controller.name", "magic"))
    assert msg == [f"controller.name: must be one of {', '.join(sorted(CONTROLLERS))}, got 'magic'"]


def test_cross_field_checks() -> None:
    d = base()
    d["dt"] = 0.01
    d["control_period"] = 0.005
    d["record_rate"] = 1000.0
    d["robots"][1]["layout"] = {"wheel_angles_deg": [0, 90, 180, 270]}
    assert problems(d) == [
        "control_period: must be >= dt (0.01), got 0.005",
        "record_rate: must be <= 1/dt (100 Hz), got 1000.0",
        "robots[1].layout.wheel_angles_deg: every robot must have 3 wheels like robots[0], got 4",
    ]
    d = base()
    d["dt"] = 0.002
    d["control_period"] = 0.005
    d["record_rate"] = 300.0
    assert problems(d) == [
        "control_period: must be a whole multiple of dt (0.002), got 0.005",
        "record_rate: 1/record_rate must be a whole multiple of dt (0.002), got 300.0",
    ]


def test_singular_wheel_layout_is_rejected() -> None:
    msg = problems(edited("robots[0].layout.wheel_angles_deg", [90, 90, 90]))
    assert len(msg) == 1
    assert msg[0].startswith("robots[0].layout.wheel_angles: layout ")
    assert "singular" in msg[0]


def test_recorded_human_checks_lengths_and_order() -> None:
    d = edited("human", {"model": "recorded", "times": [0.0, 1.0, 2.0], "forces": [[1, 0], [2, 0]]})
    assert problems(d) == ["human: times and forces must have the same length, got 3 and 2"]
    d = edited("human", {"model": "recorded", "times": [0.0], "forces": [[1, 0]]})
    assert problems(d) == [
        "human.times: must have at least 2 items, got [0.0]",
        "human.forces: must have at least 2 items, got [[1, 0]]",
    ]
    d = edited("human", {"model": "recorded", "times": [0.0, 0.0], "forces": [[1, 0], [2, 0]]})
    assert problems(d) == ["human: times must increase strictly, got [0.0, 0.0]"]


def test_top_level_must_be_a_mapping() -> None:
    assert problems([1, 2]) == ["top level: must be a mapping of keys, got list [1, 2]"]


# --- files --------------------------------------------------------------------------------


def write(tmp_path: Path, text: str | bytes, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def load_problems(arg: Any) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        load_scenario(arg)
    return info.value.problems


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    p = write(tmp_path, "robots:\n  - attachment: [0, 0]\nobject: {mass: 20\nhuman: x\n")
    (msg,) = load_problems(p)
    assert msg.startswith(f"{p}: YAML syntax error at line 4, column ")
    assert "expected ',' or '}'" in msg


def test_duplicate_key_is_an_error_with_its_line(tmp_path: Path) -> None:
    p = write(tmp_path, "robots:\n  - attachment: [0, 0]\n    mass: 3\n    mass: 4\n")
    assert load_problems(p) == [f"{p}: YAML syntax error at line 4, column 5: duplicate key 'mass'"]


def test_empty_and_comment_only_files(tmp_path: Path) -> None:
    p = write(tmp_path, "")
    assert load_problems(p) == [f"{p}: file is empty"]
    p = write(tmp_path, "# nothing here\n", "c.yaml")
    assert load_problems(p) == [f"{p}: file is empty"]


def test_non_mapping_file(tmp_path: Path) -> None:
    p = write(tmp_path, "- 1\n- 2\n")
    assert load_problems(p) == [f"{p}: top level must be a mapping of keys, got list"]


def test_binary_and_missing_files(tmp_path: Path) -> None:
    p = write(tmp_path, b"\x89PNG\r\n\x1a\n\xff\xfe")
    assert load_problems(p) == [f"{p}: not a text file (invalid UTF-8 at byte 0)"]
    p = write(tmp_path, b"a: 1\x00\n", "nul.yaml")
    assert load_problems(p) == [f"{p}: not a text file (contains NUL bytes)"]
    missing = tmp_path / "nope.yaml"
    assert load_problems(missing) == [f"{missing}: cannot read: No such file or directory"]


def test_unknown_builtin_lists_the_valid_names() -> None:
    assert load_problems("papre") == [
        f"'papre': no such file and no such built-in scenario (built-ins: {', '.join(BUILTINS)})"
    ]


def test_file_with_a_bad_value_is_reported_like_a_dict(tmp_path: Path) -> None:
    d = edited("robots[1].mass", -3)
    p = write(tmp_path, yaml.safe_dump(d))
    assert load_problems(p) == ["robots[1].mass: must be > 0, got -3"]


# --- built-ins ----------------------------------------------------------------------------


def test_builtin_names() -> None:
    assert builtin_scenarios() == BUILTINS


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_loads_and_round_trips(name: str, tmp_path: Path) -> None:
    s = load_scenario(name)
    assert s.name == name
    text = scenario_to_yaml(s)
    assert scenario_from_dict(yaml.safe_load(text)) == s
    p = write(tmp_path, text)
    assert load_scenario(p) == s
    # Every built-in starts off the path, so there is an error to correct.
    assert np.hypot(*s.initial_offset.position) > 0


def test_paper_arrangement_is_side_by_side_across_travel() -> None:
    s = load_scenario("paper")
    att = np.array([r.attachment for r in s.robots])
    np.testing.assert_array_equal(att[:, 0], [0.0, 0.0])
    assert att[0, 1] == -att[1, 1] > 0
    inline = np.array([r.attachment for r in load_scenario("paper-inline").robots])
    np.testing.assert_array_equal(inline[:, 1], [0.0, 0.0])
    assert inline[0, 0] == -inline[1, 0] > 0
    assert len(load_scenario("single").robots) == 1
    assert len(load_scenario("three-robots").robots) == 3
    assert load_scenario("slalom").path.kind == "slalom"


def test_scenario_is_frozen() -> None:
    s = load_scenario("paper")
    with pytest.raises(ValueError, match="frozen"):
        s.dt = 0.1  # type: ignore[misc]


# --- overrides ----------------------------------------------------------------------------


def test_overrides_set_values_and_wildcards() -> None:
    s = load_scenario("paper")
    t = s.with_overrides({"human.speed": 0.4, "robots[*].mass": 15, "robots[1].attachment": [0.0, -0.3]})
    assert t.human.speed == 0.4  # type: ignore[union-attr]
    assert [r.mass for r in t.robots] == [15.0, 15.0]
    assert t.robots[1].attachment == (0.0, -0.3)
    assert t.robots[0].attachment == s.robots[0].attachment
    assert s.human.speed == 0.3  # type: ignore[union-attr]  # the original is untouched
    # Equal to editing the dict by hand.
    d = copy.deepcopy(s.model_dump(mode="json"))
    d["human"]["speed"] = 0.4
    for r in d["robots"]:
        r["mass"] = 15
    d["robots"][1]["attachment"] = [0.0, -0.3]
    assert scenario_from_dict(d) == t


def test_overrides_accept_numpy_values() -> None:
    s = load_scenario("paper").with_overrides(
        {"seed": np.int64(3), "human.speed": np.float64(0.4), "robots[0].attachment": np.array([0.0, 0.3])}
    )
    assert (s.seed, s.human.speed, s.robots[0].attachment) == (3, 0.4, (0.0, 0.3))  # type: ignore[union-attr]
    assert type(s.seed) is int


def test_overrides_are_revalidated() -> None:
    s = load_scenario("paper")
    with pytest.raises(ScenarioError) as info:
        s.with_overrides({"robots[*].mass": -1, "human.sped": 1.0})
    assert info.value.problems == [
        "robots[0].mass: must be > 0, got -1",
        "robots[1].mass: must be > 0, got -1",
        "human.sped: unknown key (valid keys: handle, model, speed, gain, max_force, direction,"
        " heading_offset_deg, feedforward, noise, speed_variation)",
    ]


def test_bad_override_paths() -> None:
    s = load_scenario("paper")
    with pytest.raises(ScenarioError) as info:
        s.with_overrides({"robots[5].mass": 1, "robots..mass": 1, "dt[0]": 1, "nothing.here": 2})
    assert info.value.problems == [
        "override 'robots[5].mass': index 5 out of range (the list has 2 items)",
        "override 'robots..mass': not a key path (use name.name[i].name), bad part ''",
        "override 'dt[0]': [0] used on a value that is not a list",
        "override 'nothing.here': no key 'nothing' here",
    ]


# --- builders -----------------------------------------------------------------------------


def test_initial_pose_applies_the_offset_in_the_path_start_frame() -> None:
    from passivebot.scenario import build_path

    d = base()
    d["path"] = {"kind": "line", "length": 2.0, "heading_deg": 90.0}
    d["initial_offset"] = {"position": [0.1, 0.05], "heading_deg": 10.0}
    s = scenario_from_dict(d)
    pose = initial_object_pose(s, build_path(s))
    # Start heading +y: "along" is +y, "left" is -x.
    np.testing.assert_allclose(pose, [-0.05, 0.1, math.radians(100.0)], atol=1e-12)


def test_scenario_type() -> None:
    assert isinstance(load_scenario("single"), Scenario)


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_builds_everything_from_its_values(name: str) -> None:
    from passivebot.control import Plan
    from passivebot.human import Pusher
    from passivebot.scenario import build_human, build_path, build_plan, build_plant_params

    s = load_scenario(name)
    path = build_path(s)
    params = build_plant_params(s)
    assert params.n_robots == len(s.robots)
    assert params.dt == s.dt
    np.testing.assert_array_equal(params.attachments, [r.attachment for r in s.robots])
    assert params.handles == (s.human.handle,)
    assert [r.mass for r in params.robots] == [r.mass for r in s.robots]
    assert params.object.mass == s.object.mass
    l, w = s.object.size  # type: ignore[misc]
    assert params.object.yaw_inertia == pytest.approx(s.object.mass * (l * l + w * w) / 12)
    np.testing.assert_allclose(
        params.robots[0].robot.wheel_angles, np.radians(s.robots[0].layout.wheel_angles_deg), atol=1e-15
    )
    plan = build_plan(s, s.controller.name, path=path)
    assert isinstance(plan, Plan)
    np.testing.assert_array_equal(plan.kp, s.controller.kp * np.eye(2))
    np.testing.assert_array_equal(plan.kd, s.controller.kd * np.eye(2))
    assert plan.control_period == s.control_period
    human = build_human(s, path)
    assert isinstance(human, Pusher)
    np.testing.assert_array_equal(human.handle, s.human.handle)
    assert human.speed == s.human.speed  # type: ignore[union-attr]


def test_path_kinds_have_their_closed_form_lengths() -> None:
    from passivebot.scenario import build_path

    def length(spec: dict[str, Any]) -> float:
        return build_path(scenario_from_dict(edited("path", spec))).length

    assert length({"kind": "paper"}) == pytest.approx(3.0 + 0.75 * math.pi)
    assert length({"kind": "slalom"}) == pytest.approx(1.2 + 1.5 * math.pi)
    assert length({"kind": "loop", "width": 3.0, "height": 2.0, "corner_radius": 0.5}) == pytest.approx(
        10.0 - (8 - 2 * math.pi) * 0.5
    )
    assert length({"kind": "line", "length": 2.5, "heading_deg": 30.0}) == pytest.approx(2.5)
    assert length({"kind": "waypoints", "points": [[0, 0], [3, 0], [3, 4]]}) == pytest.approx(7.0)
    # Rounded corner of radius r at 90°: 2 r cut away, a quarter circle added.
    assert length({"kind": "waypoints", "points": [[0, 0], [3, 0], [3, 4]], "corner_radius": 1.0}) == (
        pytest.approx(7.0 - 2.0 + 0.5 * math.pi)
    )


def test_orientation_offset_reaches_the_plan() -> None:
    from passivebot.scenario import build_path, build_plan

    s = scenario_from_dict(edited("path", {"kind": "paper", "orientation_offset_deg": 90.0}))
    plan = build_plan(s, path=build_path(s))
    heading, rate = plan.desired_heading(2.0)  # on the arc, curvature 1/1.5
    assert heading == pytest.approx(float(build_path(s).heading(2.0)) + 0.5 * math.pi)
    assert rate == pytest.approx(1 / 1.5)
    plain = scenario_from_dict(base())
    assert build_plan(plain).orientation is None  # the tangent, as in the paper


def test_steering_and_recorded_humans_are_built() -> None:
    from passivebot.human import RecordedForce, SteeringHuman
    from passivebot.scenario import build_human, build_path

    s = scenario_from_dict(edited("human", {"model": "steering", "steer_gain": 50.0, "steer_share": 0.4}))
    h = build_human(s, build_path(s))
    assert isinstance(h, SteeringHuman)
    assert (h.steer_gain, h.steer_share, h.direction) == (50.0, 0.4, "path")
    rec = {"model": "recorded", "times": [0.0, 2.0], "forces": [[0.0, 0.0], [10.0, -4.0]], "handle": [-0.5, 0.0]}
    s = scenario_from_dict(edited("human", rec))
    h2 = build_human(s, build_path(s))
    assert isinstance(h2, RecordedForce)
    h2.reset(np.random.default_rng(0))
    np.testing.assert_allclose(h2.force(0.5, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), [2.5, -1.0])


def test_plant_params_carry_faults_lag_and_sensors() -> None:
    from passivebot.scenario import build_plant_params

    d = base()
    d["brakes"] = {"lag": 0.02, "faults": [{"robot": 1, "wheel": 2, "mode": "stuck_value", "value": 1.5, "at": 3.0}]}
    d["sensors"] = {"encoder_counts": 2048, "wheel_speed_noise_std": 0.01, "odometry_radius_error": -0.01}
    p = build_plant_params(scenario_from_dict(d))
    assert p.brake_time_constant == 0.02
    (f,) = p.brake_failures
    assert (f.robot, f.wheel, f.mode, f.value, f.start_time) == (1, 2, "stuck_value", 1.5, 3.0)
    assert (p.sensors.encoder_counts, p.sensors.wheel_speed_noise, p.sensors.odometry_radius_error) == (
        2048,
        0.01,
        -0.01,
    )


def test_equal_layouts_share_one_robot_and_a_signed_zero_does_not() -> None:
    """Robots are built once per layout (a run builds each several times, a sweep thousands):
    the same values give the same frozen instance, whose derived constants are then reused;
    values that ``==`` calls equal but that compute differently (-0.0 and 0.0) do not."""
    from passivebot.scenario import LayoutSpec, _omni_robot, build_plant_params

    a = _omni_robot(LayoutSpec(wheel_angles_deg=(0.0, 120.0, 240.0)))
    b = _omni_robot(LayoutSpec(wheel_angles_deg=(0.0, 120.0, 240.0)))
    c = _omni_robot(LayoutSpec(wheel_angles_deg=(-0.0, 120.0, 240.0)))
    assert a is b and a is not c
    assert math.copysign(1.0, a.wheel_angles[0]) == 1.0 and math.copysign(1.0, c.wheel_angles[0]) == -1.0
    sc = load_scenario("paper")
    plants = [build_plant_params(sc) for _ in range(2)]
    assert plants[0].robots[0].robot is plants[1].robots[1].robot  # the paper's two robots are alike


def test_equal_path_shapes_share_one_path_and_a_signed_zero_does_not() -> None:
    """build_path builds one path per shape (paths are immutable and keep their search grid):
    equal shape values give the same path, whatever the heading offset (the plan's); a
    signed zero or another value gives its own, equal to the builder's fresh result."""
    from passivebot import path as pth
    from passivebot.scenario import build_path

    paper = load_scenario("paper")
    assert build_path(paper) is build_path(load_scenario("paper"))
    assert build_path(paper) is build_path(paper.with_overrides({"path.orientation_offset_deg": 30.0}))
    fresh = pth.paper_path()
    s = np.linspace(0.0, fresh.length, 57)
    assert np.array_equal(build_path(paper).point(s), fresh.point(s))
    line = {"path": {"kind": "line", "length": 2.0, "heading_deg": 0.0}}
    a, b = build_path(paper.with_overrides(line)), build_path(paper.with_overrides(line))
    c = build_path(paper.with_overrides({"path": {"kind": "line", "length": 2.0, "heading_deg": -0.0}}))
    d = build_path(paper.with_overrides({"path": {"kind": "line", "length": 2.5, "heading_deg": 0.0}}))
    assert a is b and a is not c and a is not d and d.length == 2.5
    loop = {"path": {"kind": "loop", "width": 60.0, "height": 40.0}}
    assert build_path(paper.with_overrides(loop)) is build_path(paper.with_overrides(loop))
    pts = {"path": {"kind": "waypoints", "points": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], "corner_radius": 0.2}}
    w = build_path(paper.with_overrides(pts))
    assert w is build_path(paper.with_overrides(pts)) and w.closed is False
    assert np.array_equal(w.point(s), pth.from_waypoints([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 0.2).point(s))
