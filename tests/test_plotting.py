"""Figures and animation: files are valid, and what is drawn is exactly the data given.

The figures are tested on a synthetic, physically consistent result (robots rigidly attached to
a moving object, wheel speeds from the robots' body velocities, brake torques from the brakes'
own allocation), so these tests do not depend on the simulator.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import pytest

from passivebot.brakes import allocate_brakes, feasible_force_polygon, motion_type
from passivebot.kinematics import OmniRobot, body_from_world, rot2, world_from_body
from passivebot.plotting import (
    animate,
    check_result,
    fig_brake_torques,
    fig_feasible_polygons,
    fig_forces,
    fig_orientation,
    fig_orientation_error,
    fig_paths,
    fig_polygon_atlas,
    orientation_error_deg,
    plot_comparison,
    plot_result,
    polygon_atlas,
    robots_of,
    save_figure,
    table1_wheel_signs,
)
from passivebot.plotting import animation as anim
from passivebot.plotting.figures import new_figure, scenario_value, wrap_angle

PRP = OmniRobot()


def _line(ax: Any, label: str) -> Any:
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(found) == 1, f"expected one line {label!r}, got {[ln.get_label() for ln in ax.get_lines()]}"
    return found[0]


def _inside(poly: np.ndarray, p: np.ndarray, tol: float = 1e-9) -> bool:
    """Point in a CCW convex polygon (a point or segment counts when p is on it)."""
    if len(poly) == 1:
        return bool(np.linalg.norm(p - poly[0]) <= tol)
    if len(poly) == 2:
        a, b = poly
        d = b - a
        s = np.clip(np.dot(p - a, d) / np.dot(d, d), 0, 1)
        return bool(np.linalg.norm(a + s * d - p) <= tol)
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < -tol:
            return False
    return True


def make_result(controller: str = "distributed", *, T: int = 61, wobble: float = 0.02, seed: int = 0) -> Any:
    """A synthetic Result: two PRPs rigidly carrying an object whose heading crosses +-180 deg."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, T)
    att = np.array([[0.0, 0.25], [0.0, -0.25]])
    theta_d = math.pi - 0.05 + 0.1 * t / t[-1]  # crosses +pi: tests wrapping and unwrapping
    theta = theta_d + wobble * np.sin(2 * t)
    p = np.stack([-0.3 * t, 0.05 * np.sin(t)], axis=1)
    obj = np.column_stack([p, wrap_angle(theta)])
    desired = np.column_stack([-0.3 * t, np.zeros(T), wrap_angle(theta_d)])
    n = len(att)
    centres = p[:, None, :] + np.einsum("tij,nj->tni", rot2(theta), att)
    psi = theta[:, None] + 0.1 * np.sin(t)[:, None] * np.array([1.0, -1.0])
    robot_pose = np.concatenate([centres, psi[..., None]], axis=-1)
    v_world = np.gradient(centres, t, axis=0)
    omega = np.gradient(psi, t, axis=0)
    nu = np.concatenate([body_from_world(psi, v_world), omega[..., None]], axis=-1)
    speeds = PRP.wheel_speeds(nu)
    fv_world = rng.normal(0.0, 15.0, size=(T, n, 2))
    alloc = allocate_brakes(PRP, speeds, body_from_world(psi, fv_world))
    return SimpleNamespace(
        t=t,
        object_pose=obj,
        desired_pose=desired,
        orientation_error=wrap_angle(theta - theta_d),
        robot_pose=robot_pose,
        wheel_speeds=speeds,
        brake_commands=alloc.commands,
        brake_torques=alloc.torques,
        human_force=rng.normal(0.0, 20.0, size=(T, 2)),
        virtual_force=fv_world,
        brake_force=world_from_body(psi, alloc.force),
        assist_force=world_from_body(psi, alloc.assist),
        feasible=alloc.feasible,
        path_points=np.stack([np.linspace(0, -1, 20), np.zeros(20)], axis=1),
        attachments=att,
        max_brake_torque=np.array([PRP.max_brake_torque] * n),
        controller=controller,
        robots=(PRP, PRP),
        scenario=None,
        metrics={},
    )


@pytest.fixture(scope="module")
def res() -> Any:
    return make_result()


# --------------------------------------------------------------------------- save_figure


def test_save_figure_writes_valid_png_and_svg_atomically(tmp_path: Path) -> None:
    fig, axes = new_figure()
    axes[0, 0].plot([0, 1], [0, 1])
    paths = save_figure(fig, tmp_path / "sub" / "fig")
    assert paths == [tmp_path / "sub" / "fig.png", tmp_path / "sub" / "fig.svg"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert ET.parse(paths[1]).getroot().tag == "{http://www.w3.org/2000/svg}svg"
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["fig.png", "fig.svg"]  # no temp files left


def test_save_figure_keeps_dots_in_the_name(tmp_path: Path) -> None:
    fig, _ = new_figure()
    assert save_figure(fig, tmp_path / "run.v2", formats=("png",)) == [tmp_path / "run.v2.png"]


def test_save_figure_rejects_unknown_format(tmp_path: Path) -> None:
    fig, _ = new_figure()
    with pytest.raises(ValueError, match=r"^formats: unsupported format 'jpg'; choose from png, svg, pdf$"):
        save_figure(fig, tmp_path / "fig", formats=("png", "jpg"))
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- Figs. 10–12


def test_orientation_error_is_the_recorded_error_in_degrees(res: Any) -> None:
    # Actual - desired = 0.02 sin 2t rad by construction, although both headings wrap at +-pi.
    np.testing.assert_allclose(orientation_error_deg(res), np.degrees(0.02 * np.sin(2 * res.t)), atol=1e-9)


def test_scenario_value_reads_dicts_and_models() -> None:
    d = SimpleNamespace(scenario={"robots": [{"layout": {"wheel_radius": 0.07}}], "object": {"size": [1.2, 0.6]}})
    assert scenario_value(d, "robots", 0, "layout", "wheel_radius") == 0.07
    assert scenario_value(d, "robots", 3, "layout") is None
    assert scenario_value(d, "human", "handle") is None
    m = SimpleNamespace(scenario=SimpleNamespace(object=SimpleNamespace(size=(2.0, 1.0))))
    assert scenario_value(m, "object", "size") == (2.0, 1.0)


def test_fig12_plots_the_orientation_error_of_each_controller(res: Any) -> None:
    other = make_result("nondistributed", wobble=0.08)
    fig = fig_orientation_error({"nondistributed": other, "distributed": res})
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert len(axes) == 2
    for ax, r, w in zip(axes, (other, res), (0.08, 0.02), strict=True):
        line = _line(ax, "orientation error")
        np.testing.assert_allclose(line.get_xdata(), r.t)
        np.testing.assert_allclose(line.get_ydata(), np.degrees(w * np.sin(2 * r.t)), atol=1e-9)
        rms = math.degrees(w) * math.sqrt(np.mean(np.sin(2 * r.t) ** 2))
        assert ax.get_title().endswith(f"RMS {rms:.2f}°")
    assert axes[0].get_title().startswith("(a) nondistributed")
    assert axes[1].get_title().startswith("(b) distributed")
    # One scale for both (peaks 0.08 rad and 0.02 rad: no outlier).
    peak = 1.1 * math.degrees(0.08) * np.max(np.abs(np.sin(2 * other.t)))
    assert axes[0].get_ylim() == axes[1].get_ylim() == pytest.approx((-peak, peak))


def test_fig12_gives_an_outlier_its_own_scale(res: Any) -> None:
    wild = make_result("free", wobble=1.0)
    # Two wild runs of four (as "free" and a failing controller on the paper scenario).
    fig = fig_orientation_error({"free": wild, "a": res, "b": res, "c": wild})
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert [ax.get_title().endswith("(own scale)") for ax in axes] == [True, False, False, True]
    peak = 1.1 * math.degrees(0.02) * np.max(np.abs(np.sin(2 * res.t)))
    assert axes[1].get_ylim() == axes[2].get_ylim() == pytest.approx((-peak, peak))
    assert axes[0].get_ylim()[1] > 50  # the wild run (about 57 deg) is not clipped


def test_fig11_desired_is_continuous_and_actual_matches_modulo_360(res: Any) -> None:
    ax = fig_orientation({"d": res}).axes[0]
    desired = np.asarray(_line(ax, "desired").get_ydata())
    actual = np.asarray(_line(ax, "actual").get_ydata())
    assert np.max(np.abs(np.diff(desired))) < 1.0  # no 360 deg jump where the heading crosses 180
    np.testing.assert_allclose(desired, np.degrees(math.pi - 0.05 + 0.1 * res.t / res.t[-1]), atol=1e-9)
    d = (actual - np.degrees(res.object_pose[:, 2])) % 360.0
    np.testing.assert_allclose(np.minimum(d, 360.0 - d), 0.0, atol=1e-9)


def test_fig10_draws_every_path_with_equal_axes(res: Any) -> None:
    fig = fig_paths({"a": res, "b": res, "c": res})
    axes = [ax for ax in fig.axes if ax.get_lines()]
    assert len(axes) == 3
    ax = axes[0]
    assert ax.get_aspect() == 1.0
    np.testing.assert_allclose(np.column_stack(_line(ax, "desired path").get_data()), res.path_points)
    np.testing.assert_allclose(np.column_stack(_line(ax, "representative point").get_data()), res.object_pose[:, :2])
    for k in range(2):
        np.testing.assert_allclose(np.column_stack(_line(ax, f"robot {k + 1}").get_data()), res.robot_pose[:, k, :2])


def test_inconsistent_result_shapes_are_named(res: Any) -> None:
    bad = SimpleNamespace(**{**vars(res), "object_pose": res.object_pose[:-1]})
    with pytest.raises(ValueError, match=r"^result\.object_pose: must have shape \(T, 3\) = \(61, 3\), got \(60, 3\)$"):
        fig_paths({"x": bad})
    bad = SimpleNamespace(**{**vars(res), "brake_torques": res.brake_torques[:, :1]})
    with pytest.raises(ValueError, match=r"^result\.brake_torques: must have shape \(T, n, k\) = \(61, 2, \?\), got"):
        fig_brake_torques(bad)
    bad = SimpleNamespace(**{**vars(res), "human_force": None})
    with pytest.raises(ValueError, match=r"^result\.human_force: missing$"):
        list(anim.render_frames(bad, 2))
    check_result(res)  # the consistent one passes


def test_comparison_figures_need_a_result() -> None:
    with pytest.raises(ValueError, match=r"^results: need at least one \{label: result\} entry"):
        fig_paths({})


# --------------------------------------------------------------------------- diagnostics


def test_forces_figure_plots_human_and_assist_magnitudes(res: Any) -> None:
    top, bottom = fig_forces(res).axes
    np.testing.assert_allclose(_line(top, "|F_h|").get_ydata(), np.hypot(*res.human_force.T))
    np.testing.assert_allclose(_line(top, "F_h y").get_ydata(), res.human_force[:, 1])
    for k in range(2):
        np.testing.assert_allclose(
            _line(bottom, f"robot {k + 1} |F_a|").get_ydata(), np.linalg.norm(res.assist_force[:, k], axis=1)
        )


def test_brake_torque_figure_plots_torques_within_their_limits(res: Any) -> None:
    axes = fig_brake_torques(res).axes
    assert len(axes) == 2
    for j, ax in enumerate(axes):
        for i in range(3):
            np.testing.assert_allclose(_line(ax, f"wheel {i + 1}").get_ydata(), res.brake_torques[:, j, i])
        assert set(_line(ax, "+tau_max").get_ydata()) == {5.6}
        assert set(_line(ax, "-tau_max").get_ydata()) == {-5.6}
    assert np.all(np.abs(res.brake_torques) <= 5.6 + 1e-9)


def test_feasible_polygon_figure_draws_the_brakes_polygon_and_forces(res: Any) -> None:
    fig = fig_feasible_polygons(res, times=[0.5, 2.0])
    assert len(fig.axes) == 4  # 2 instants x 2 robots
    for row, tq in enumerate((0.5, 2.0)):
        i = int(np.argmin(np.abs(res.t - tq)))
        for k in range(2):
            ax = fig.axes[2 * row + k]
            assert ax.get_title() == f"robot {k + 1}, t = {res.t[i]:.2f} s"
            (patch,) = ax.patches
            expected = feasible_force_polygon(PRP, res.wheel_speeds[i, k])
            np.testing.assert_allclose(patch.get_xy()[: len(expected)], expected)
            psi = res.robot_pose[i, k, 2]
            fv = np.ravel(_line(ax, "virtual force").get_data())
            np.testing.assert_allclose(fv, body_from_world(psi, res.virtual_force[i, k]))
            realised = np.ravel(_line(ax, "brake force (realised)").get_data())
            allocated = np.ravel(_line(ax, "brake force (allocated)").get_data())
            # The torques recorded make exactly the allocated force, and it is feasible.
            np.testing.assert_allclose(realised, allocated, atol=1e-9)
            assert _inside(expected, realised, tol=1e-6)


def test_feasible_polygon_figure_rejects_times_outside_the_run(res: Any) -> None:
    with pytest.raises(ValueError, match=r"^times: 9\.0 is outside the run \[0, 3\] s$"):
        fig_feasible_polygons(res, times=[9.0])


def test_robots_of_builds_layouts_from_the_scenario(res: Any) -> None:
    layout = SimpleNamespace(
        wheel_angles_deg=(90.0, 210.0, 330.0),
        wheel_radius=0.05,
        wheel_distance=0.2,
        max_brake_torque=5.6,
        speed_eps=1e-6,
    )
    r = SimpleNamespace(**{**vars(res), "robots": None})
    r.scenario = SimpleNamespace(robots=(SimpleNamespace(layout=layout),) * 2)
    got = robots_of(r)
    assert len(got) == 2
    np.testing.assert_allclose(got[0].wheel_jacobian, PRP.wheel_jacobian, atol=1e-12)
    # A saved result holds the scenario as a JSON dict, lists instead of tuples.
    r.scenario = {"robots": [{"layout": {**vars(layout), "wheel_angles_deg": [90.0, 210.0, 330.0]}}] * 2}
    assert robots_of(r) == got
    r.scenario = None
    with pytest.raises(ValueError, match=r"^robots: cannot find the robot layouts of this result"):
        robots_of(r)
    r.robots = (PRP,)
    with pytest.raises(ValueError, match=r"^robots: need 2 layouts, one per robot, got 1$"):
        robots_of(r)


# --------------------------------------------------------------------------- polygon atlas


def test_table1_sign_patterns_are_the_brakes_motion_types() -> None:
    signs = table1_wheel_signs(3)
    assert signs.tolist()[:2] == [[1, 1, 1], [1, 1, -1]] and signs.tolist()[-1] == [-1, -1, -1]
    for j, row in enumerate(signs):
        assert motion_type(PRP, row.astype(float)) == j + 1


def test_polygon_atlas_shows_every_motion_type_and_rest() -> None:
    fig = fig_polygon_atlas(PRP)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 9
    rest = feasible_force_polygon(PRP, np.zeros(3))
    for j, ax in enumerate(axes[:8]):
        assert ax.get_title().startswith(f"type {j + 1}: ")
        expected = feasible_force_polygon(PRP, table1_wheel_signs(3)[j].astype(float))
        (patch,) = ax.patches
        np.testing.assert_allclose(patch.get_xy()[: len(expected)], expected)
        # A turning wheel can only brake one way, so every motion's set lies inside the rest set.
        assert all(_inside(rest, v, tol=1e-9) for v in expected)
    # All wheels turning the same way: zero moment forces every torque to 0 (the set is {0}).
    for j in (0, 7):
        np.testing.assert_allclose(axes[j].patches[0].get_xy(), 0.0, atol=1e-12)
    assert axes[8].get_title() == "at rest"
    np.testing.assert_allclose(axes[8].patches[0].get_xy()[: len(rest)], rest)


def test_polygon_atlas_writes_files(tmp_path: Path) -> None:
    paths = polygon_atlas(PRP, tmp_path / "atlas")
    assert [p.name for p in paths] == ["atlas.png", "atlas.svg"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_plot_result_and_comparison_write_all_figures(res: Any, tmp_path: Path) -> None:
    names = {p.name for p in plot_result(res, tmp_path / "one", formats=("png",))}
    assert names == {
        "fig10_paths.png",
        "fig11_orientation.png",
        "fig12_orientation_error.png",
        "forces.png",
        "brake_torques.png",
        "feasible_polygons.png",
    }
    cmp = plot_comparison({"a": res, "b": res}, tmp_path / "cmp", formats=("svg",))
    assert [p.name for p in cmp] == ["fig10_paths.svg", "fig11_orientation.svg", "fig12_orientation_error.svg"]


# --------------------------------------------------------------------------- animation


def test_frame_indices_spread_over_the_run() -> None:
    np.testing.assert_array_equal(anim.frame_indices(61, 5), [0, 15, 30, 45, 60])
    np.testing.assert_array_equal(anim.frame_indices(3, 5), [0, 0, 1, 2, 2])
    with pytest.raises(ValueError, match=r"^frames: must be an int >= 1, got 0$"):
        anim.frame_indices(10, 0)


def test_object_outline_from_scenario_size_else_from_attachments(res: Any) -> None:
    assert anim.object_outline(res) == pytest.approx((0.6, 1.1))
    r = SimpleNamespace(**{**vars(res), "scenario": {"object": {"size": [1.2, 0.6]}}})
    assert anim.object_outline(r) == (1.2, 0.6)


def test_gif_has_the_requested_frames(res: Any, tmp_path: Path) -> None:
    out = animate(res, tmp_path / "run.gif", frames=7, fps=10)
    assert out == tmp_path / "run.gif"
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 7
    assert frames.shape[1:3] == (576, 768)
    assert not np.array_equal(frames[0], frames[-1])  # the object moved
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]


def test_mp4_has_the_requested_frames_and_fps(res: Any, tmp_path: Path) -> None:
    if not anim.ffmpeg_available():
        pytest.skip("ffmpeg not available")
    out = animate(res, tmp_path / "run.mp4", frames=9, fps=12)
    assert out == tmp_path / "run.mp4"
    with iio2.get_reader(out) as reader:
        assert reader.get_meta_data()["fps"] == pytest.approx(12)
        assert sum(1 for _ in reader) == 9


def test_mp4_falls_back_to_gif_without_ffmpeg(res: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(anim, "ffmpeg_available", lambda: False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = animate(res, tmp_path / "run.mp4", frames=4)
    assert out == tmp_path / "run.gif"
    assert any("ffmpeg is not available" in str(w.message) for w in caught)
    assert iio.imread(out, index=None).shape[0] == 4


def test_animation_rejects_unknown_suffix(res: Any, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"^out: suffix must be one of \.mp4, \.gif, got '\.avi'$"):
        animate(res, tmp_path / "run.avi")


def test_importing_plotting_does_not_import_matplotlib() -> None:
    code = "import sys, passivebot.plotting; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_blitted_frames_match_full_redraws(res: Any) -> None:
    fast = list(anim.render_frames(res, 4))
    full = list(anim.render_frames(res, 4, blit=False))
    assert len(fast) == len(full) == 4
    for a, b in zip(fast, full, strict=True):
        assert a.shape == b.shape == (576, 768, 3)
        # Only draw order differs (moving artists go over the grid): under 1 % of the pixels.
        assert np.mean(np.any(a != b, axis=-1)) < 0.01
    assert np.mean(np.any(fast[0] != fast[-1], axis=-1)) > 0.001  # and the frames do change
