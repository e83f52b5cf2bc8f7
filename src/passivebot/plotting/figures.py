"""Static figures of simulation results: the paper's Figs. 10–12 and diagnostics.

Every figure function builds a :class:`matplotlib.figure.Figure` on the Agg canvas (no pyplot,
no global backend switch, so importing this module never touches a user's interactive
session) and returns it; :func:`save_figure` writes it atomically. Matplotlib is imported
inside the functions, so ``import passivebot.plotting`` stays cheap.

Functions take any object with the attributes of ``passivebot.result.Result`` (the
:class:`ResultLike` protocol), so they work on a loaded result and on a synthetic one alike.
Comparison figures take a mapping ``{label: result}`` and draw one panel per entry, side by
side, as the paper does for the non-distributed and the distributed algorithm.

Angles are radians in the data and degrees in the figures (DESIGN.md).
"""

from __future__ import annotations

import itertools
import math
import os
import string
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.kinematics import OmniRobot, _body_from_world

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "FIGURE_FORMATS",
    "ResultLike",
    "check_result",
    "fig_brake_torques",
    "fig_feasible_polygons",
    "fig_forces",
    "fig_orientation",
    "fig_orientation_error",
    "fig_paths",
    "fig_polygon_atlas",
    "new_figure",
    "orientation_error_deg",
    "plot_comparison",
    "plot_result",
    "polygon_atlas",
    "robots_of",
    "save_figure",
    "scenario_value",
    "table1_wheel_signs",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]

#: Formats :func:`save_figure` accepts.
FIGURE_FORMATS: tuple[str, ...] = ("png", "svg", "pdf")

# One colour per robot, kept fixed across figures so robot k looks the same everywhere.
_ROBOT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink")


class ResultLike(Protocol):
    """What the figures read from a result (``passivebot.result.Result`` satisfies it).

    Shapes: ``T`` samples, ``n`` robots, ``k`` wheels per robot, ``P`` path points. World
    frame unless said otherwise; SI units, radians.
    """

    @property
    def t(self) -> FloatArray:
        """Sample times (T,), s."""

    @property
    def object_pose(self) -> FloatArray:
        """Representative point and heading (T, 3): x, y (m), theta (rad)."""

    @property
    def desired_pose(self) -> FloatArray:
        """Desired pose of the representative point (T, 3)."""

    @property
    def robot_pose(self) -> FloatArray:
        """Robot centre poses (T, n, 3): x, y (m), psi (rad)."""

    @property
    def wheel_speeds(self) -> FloatArray:
        """Wheel speeds (T, n, k), rad/s."""

    @property
    def brake_torques(self) -> FloatArray:
        """Signed applied brake torques (T, n, k), N m."""

    @property
    def human_force(self) -> FloatArray:
        """Human force (T, 2), world, N."""

    @property
    def orientation_error(self) -> FloatArray:
        """Object heading minus desired heading, wrapped, (T,), rad."""

    @property
    def virtual_force(self) -> FloatArray:
        """Virtual force of each robot (T, n, 2), world, N."""

    @property
    def brake_force(self) -> FloatArray:
        """Allocated brake force of each robot (T, n, 2), world, N."""

    @property
    def assist_force(self) -> FloatArray:
        """Force the human must add at each robot (T, n, 2), world, N."""

    @property
    def path_points(self) -> FloatArray:
        """Desired path of the representative point (P, 2), m."""

    @property
    def attachments(self) -> FloatArray:
        """Robot attachment points (n, 2), object frame, m."""

    @property
    def max_brake_torque(self) -> FloatArray:
        """Brake limit of each robot (n,), N m."""

    @property
    def controller(self) -> str:
        """Controller name."""

    @property
    def scenario(self) -> Any:
        """The scenario that produced the result (a dict or a ``Scenario``)."""


# --------------------------------------------------------------------------- helpers


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Angle(s) wrapped to ``[-pi, pi)``, rad, any shape."""
    a = np.asarray(angle, dtype=float)
    return np.asarray((a + math.pi) % (2 * math.pi) - math.pi)


def orientation_error_deg(result: ResultLike) -> FloatArray:
    """The recorded orientation error (actual minus desired heading, wrapped), degrees, (T,).

    The quantity of the paper's Fig. 12.
    """
    return np.degrees(np.asarray(result.orientation_error, dtype=float))


# Trailing shape of each array field, by the symbols T (samples), n (robots), k (wheels), P.
_SHAPES: dict[str, tuple[str | int, ...]] = {
    "t": ("T",),
    "object_pose": ("T", 3),
    "desired_pose": ("T", 3),
    "orientation_error": ("T",),
    "robot_pose": ("T", "n", 3),
    "wheel_speeds": ("T", "n", "k"),
    "brake_torques": ("T", "n", "k"),
    "human_force": ("T", 2),
    "virtual_force": ("T", "n", 2),
    "brake_force": ("T", "n", 2),
    "assist_force": ("T", "n", 2),
    "path_points": ("P", 2),
    "attachments": ("n", 2),
    "max_brake_torque": ("n",),
}


def check_result(result: ResultLike, fields: Sequence[str] | None = None) -> None:
    """Check that a result's arrays have consistent shapes (the figures' input boundary).

    Parameters
    ----------
    result : ResultLike
    fields : sequence of str, optional
        The fields to check (default: all that the figures read).

    Raises
    ------
    ValueError
        Naming the first missing field or the first shape that disagrees, e.g.
        ``result.object_pose: must have shape (T, 3) = (61, 3), got (60, 3)``.
    """
    sizes: dict[str, int] = {}
    for name in fields if fields is not None else _SHAPES:
        want = _SHAPES[name]
        value = getattr(result, name, None)
        if value is None:
            raise ValueError(f"result.{name}: missing")
        got = np.shape(value)
        ok = len(got) == len(want)
        if ok:
            for sym, g in zip(want, got, strict=True):
                if isinstance(sym, int):
                    ok = ok and g == sym
                else:
                    ok = ok and sizes.setdefault(sym, g) == g
        if not ok or (got and got[0] == 0):
            named = ", ".join(str(x) for x in want)
            known = ", ".join(str(sizes.get(x, "?")) if isinstance(x, str) else str(x) for x in want)
            raise ValueError(f"result.{name}: must have shape ({named}) = ({known}), got {got}")


def scenario_value(result: ResultLike, *keys: str | int) -> Any:
    """``result.scenario[k1][k2]…``, or None where the path does not exist.

    A saved result holds its scenario as a JSON dict, a fresh one may hold a model: both work
    (keys are tried as mapping keys, sequence indices, then attributes).
    """
    node: Any = getattr(result, "scenario", None)
    for key in keys:
        if node is None:
            return None
        if isinstance(key, int):
            node = node[key] if isinstance(node, Sequence) and -len(node) <= key < len(node) else None
        elif isinstance(node, Mapping):
            node = node.get(key)
        else:
            node = getattr(node, key, None)
    return node


def _robot_from_layout(layout: Any) -> OmniRobot:
    """An OmniRobot from a scenario layout (``LayoutSpec`` or its dict; degrees there, radians here)."""

    def get(key: str) -> Any:
        value = layout[key] if isinstance(layout, Mapping) else getattr(layout, key)
        return tuple(value) if isinstance(value, list) else value

    return OmniRobot(
        wheel_angles=tuple(math.radians(a) for a in get("wheel_angles_deg")),
        wheel_radius=get("wheel_radius"),
        wheel_distance=get("wheel_distance"),
        max_brake_torque=get("max_brake_torque"),
        speed_eps=get("speed_eps"),
    )


def robots_of(result: ResultLike) -> tuple[OmniRobot, ...]:
    """The robot layouts of a result: one :class:`OmniRobot` per robot.

    Taken from ``result.robots`` when it holds ``OmniRobot`` instances, else built from the
    scenario's ``robots[i].layout`` (``passivebot.scenario.LayoutSpec``, or its dict in a
    saved result). The figures that need a layout also take an explicit ``robots=``
    argument, which wins.

    Raises
    ------
    ValueError
        When no layout can be found, or their number is not the number of robots.
    """
    n = np.asarray(result.robot_pose).shape[1]
    direct = getattr(result, "robots", None)
    layouts: tuple[OmniRobot, ...] = ()
    if isinstance(direct, Iterable) and not isinstance(direct, str | bytes):
        seq = tuple(direct)
        if seq and all(isinstance(r, OmniRobot) for r in seq):
            layouts = seq
    if not layouts:
        specs = scenario_value(result, "robots")
        try:
            layouts = tuple(
                _robot_from_layout(scenario_value(result, "robots", i, "layout")) for i in range(len(specs))
            )
        except (AttributeError, TypeError, KeyError):
            raise ValueError(
                f"robots: cannot find the robot layouts of this result (controller {result.controller!r}); "
                "pass robots= explicitly"
            ) from None
    if len(layouts) != n:
        raise ValueError(f"robots: need {n} layouts, one per robot, got {len(layouts)}")
    return layouts


def table1_wheel_signs(n_wheels: int = 3) -> NDArray[np.int8]:
    """Wheel-speed sign patterns of the motion types, numbered as the paper's Table I.

    Motion type ``j`` (1-based) has wheel ``i`` turning backwards when bit ``k - 1 - i`` of
    ``j - 1`` is set, so for three wheels type 1 is ``(+, +, +)``, type 2 ``(+, +, -)``, …,
    type 8 ``(-, -, -)`` (the columns of Table I, and ``passivebot.brakes.motion_type``).

    Returns
    -------
    ndarray of int8, shape (2**n_wheels, n_wheels)
        Entries +1 / -1; row ``j - 1`` is motion type ``j``.
    """
    if not isinstance(n_wheels, int) or n_wheels < 1:
        raise ValueError(f"n_wheels: must be an int >= 1, got {n_wheels!r}")
    rows = list(itertools.product((1, -1), repeat=n_wheels))
    return np.asarray(rows, dtype=np.int8)


def new_figure(
    nrows: int = 1,
    ncols: int = 1,
    *,
    panel_size: tuple[float, float] = (4.5, 3.6),
    sharex: bool = False,
    sharey: bool = False,
) -> tuple[Figure, NDArray[Any]]:
    """A Figure on the Agg canvas with a 2-D array of axes (nrows, ncols).

    Built without pyplot: no global state, nothing to close, safe in threads and tests.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(panel_size[0] * ncols, panel_size[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, sharey=sharey, squeeze=False)
    return fig, axes


def save_figure(
    fig: Figure, path: str | os.PathLike[str], formats: Sequence[str] = ("png", "svg"), *, dpi: float = 150.0
) -> list[Path]:
    """Write ``fig`` as ``<path>.<fmt>`` for each format, atomically.

    Each file is written to a temporary name in the same directory and moved into place with
    :func:`os.replace`, so a reader never sees a half-written figure.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        Output path without suffix (``results/fig10`` → ``results/fig10.png``, …). Missing
        parent directories are created.
    formats : sequence of str
        Any of ``FIGURE_FORMATS``.
    dpi : float
        Resolution of raster formats, dots per inch.

    Returns
    -------
    list of Path
        The written files, in the order of ``formats``.
    """
    fmts = [formats] if isinstance(formats, str) else list(formats)
    if not fmts:
        raise ValueError("formats: need at least one format, got []")
    for f in fmts:
        if f not in FIGURE_FORMATS:
            raise ValueError(f"formats: unsupported format {f!r}; choose from {', '.join(FIGURE_FORMATS)}")
    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for f in fmts:
        target = base.with_name(f"{base.name}.{f}")
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        try:
            fig.savefig(tmp, format=f, dpi=dpi)
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()
        written.append(target)
    return written


def _panel_title(i: int, label: str) -> str:
    # The paper labels side-by-side panels (a), (b), ...
    letter = string.ascii_lowercase[i] if i < 26 else str(i + 1)
    return f"({letter}) {label}"


def _check_results(results: Mapping[str, ResultLike], fields: Sequence[str]) -> list[tuple[str, ResultLike]]:
    items = list(results.items())
    if not items:
        raise ValueError("results: need at least one {label: result} entry, got an empty mapping")
    for _, res in items:
        check_result(res, fields)
    return items


# --------------------------------------------------------------------------- Figs. 10–12


def fig_paths(results: Mapping[str, ResultLike]) -> Figure:
    """Paths of each robot and of the representative point against the desired path (Fig. 10).

    One panel per entry, equal axes, metres. Line labels: ``"desired path"``,
    ``"representative point"``, ``"robot 1"`` … ``"robot n"``.
    """
    items = _check_results(results, ("t", "path_points", "object_pose", "robot_pose"))
    # Axes not shared: a run that leaves the path (e.g. "free") must not shrink the others.
    fig, axes = new_figure(1, len(items), panel_size=(4.8, 4.4))
    for i, (label, res) in enumerate(items):
        ax: Axes = axes[0, i]
        path = np.asarray(res.path_points)
        obj = np.asarray(res.object_pose)
        rob = np.asarray(res.robot_pose)
        ax.plot(path[:, 0], path[:, 1], "k--", lw=1.2, label="desired path")
        ax.plot(obj[:, 0], obj[:, 1], color="tab:red", lw=1.6, label="representative point")
        for k in range(rob.shape[1]):
            ax.plot(
                rob[:, k, 0],
                rob[:, k, 1],
                color=_ROBOT_COLOURS[k % len(_ROBOT_COLOURS)],
                lw=1.2,
                label=f"robot {k + 1}",
            )
        ax.plot(obj[:1, 0], obj[:1, 1], "o", color="tab:red", ms=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(_panel_title(i, label))
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle("Path following (Fig. 10)")
    return fig


def fig_orientation(results: Mapping[str, ResultLike]) -> Figure:
    """Object orientation against time, desired and actual, degrees (Fig. 11).

    The desired heading is unwrapped; the actual one is drawn as desired plus the wrapped
    error, so a heading that crosses ±180° does not jump by 360° against its reference. Line
    labels ``"desired"`` and ``"actual"``.
    """
    items = _check_results(results, ("t", "desired_pose", "orientation_error"))
    fig, axes = new_figure(1, len(items))
    for i, (label, res) in enumerate(items):
        ax: Axes = axes[0, i]
        t = np.asarray(res.t)
        desired = np.degrees(np.unwrap(np.asarray(res.desired_pose)[:, 2]))
        ax.plot(t, desired, "k--", lw=1.2, label="desired")
        ax.plot(t, desired + orientation_error_deg(res), color="tab:red", lw=1.4, label="actual")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("orientation [deg]")
        ax.set_title(_panel_title(i, label))
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle("Object orientation (Fig. 11)")
    return fig


def fig_orientation_error(results: Mapping[str, ResultLike]) -> Figure:
    """Orientation error (actual − desired) against time, degrees (Fig. 12).

    Panels share one y scale so the controllers compare at a glance, except an outlier (peak
    error over four times the smallest peak, e.g. the brake-free run) which gets its own
    scale and says so in its title. Each title carries the RMS error. Line label
    ``"orientation error"``.
    """
    items = _check_results(results, ("t", "orientation_error"))
    fig, axes = new_figure(1, len(items))
    peaks = np.array([float(np.max(np.abs(orientation_error_deg(r)), initial=0.0)) for _, r in items])
    best = float(np.min(peaks))
    outlier = peaks > 4.0 * best if best > 0 else np.zeros(len(items), dtype=bool)
    common = 1.1 * float(np.max(peaks[~outlier], initial=0.0)) or 1.0
    for i, (label, res) in enumerate(items):
        ax: Axes = axes[0, i]
        t = np.asarray(res.t)
        err = orientation_error_deg(res)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.plot(t, err, color="tab:red", lw=1.4, label="orientation error")
        rms = float(np.sqrt(np.mean(err**2)))
        ax.set_xlabel("time [s]")
        ax.set_ylabel("orientation error [deg]")
        own = " (own scale)" if outlier[i] else ""
        if not outlier[i]:
            ax.set_ylim(-common, common)
        ax.set_title(f"{_panel_title(i, label)} — RMS {rms:.2f}°{own}")
        ax.grid(True, alpha=0.3)
    fig.suptitle("Orientation error (Fig. 12)")
    return fig


# --------------------------------------------------------------------------- diagnostics


def fig_forces(result: ResultLike) -> Figure:
    """Human force and the assist force each robot asks of the human, against time.

    Top: the human force's world components and magnitude (labels ``"F_h x"``, ``"F_h y"``,
    ``"|F_h|"``). Bottom: ``|F_a|`` per robot (``"robot k |F_a|"``), N.
    """
    check_result(result, ("t", "robot_pose", "human_force", "assist_force"))
    t = np.asarray(result.t)
    fh = np.asarray(result.human_force)
    fa = np.asarray(result.assist_force)
    fig, axes = new_figure(2, 1, panel_size=(7.0, 2.8), sharex=True)
    top: Axes = axes[0, 0]
    top.plot(t, fh[:, 0], lw=1.0, label="F_h x")
    top.plot(t, fh[:, 1], lw=1.0, label="F_h y")
    top.plot(t, np.linalg.norm(fh, axis=1), "k", lw=1.4, label="|F_h|")
    top.set_ylabel("human force [N]")
    top.legend(loc="best", fontsize="small")
    top.grid(True, alpha=0.3)
    bottom: Axes = axes[1, 0]
    for k in range(fa.shape[1]):
        bottom.plot(
            t,
            np.linalg.norm(fa[:, k], axis=1),
            color=_ROBOT_COLOURS[k % len(_ROBOT_COLOURS)],
            lw=1.2,
            label=f"robot {k + 1} |F_a|",
        )
    bottom.set_ylabel("assist force [N]")
    bottom.set_xlabel("time [s]")
    bottom.legend(loc="best", fontsize="small")
    bottom.grid(True, alpha=0.3)
    fig.suptitle(f"Human and assist forces ({result.controller})")
    return fig


def fig_brake_torques(result: ResultLike) -> Figure:
    """Applied brake torques against time with their ±limits, one panel per robot.

    Line labels ``"wheel i"`` and ``"+tau_max"`` / ``"-tau_max"``, N m.
    """
    check_result(result, ("t", "robot_pose", "brake_torques", "max_brake_torque"))
    t = np.asarray(result.t)
    tau = np.asarray(result.brake_torques)
    limits = np.broadcast_to(np.asarray(result.max_brake_torque, dtype=float), (tau.shape[1],))
    n, k = tau.shape[1], tau.shape[2]
    fig, axes = new_figure(n, 1, panel_size=(7.0, 2.4), sharex=True)
    for j in range(n):
        ax: Axes = axes[j, 0]
        for i in range(k):
            ax.plot(t, tau[:, j, i], lw=1.0, label=f"wheel {i + 1}")
        ax.axhline(limits[j], color="k", ls="--", lw=0.9, label="+tau_max")
        ax.axhline(-limits[j], color="k", ls="--", lw=0.9, label="-tau_max")
        ax.set_ylabel("torque [N m]")
        ax.set_title(f"robot {j + 1}", fontsize="medium")
        ax.legend(loc="upper right", fontsize="x-small", ncols=k + 2)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Brake torques ({result.controller})")
    return fig


def _draw_polygon(ax: Axes, poly: FloatArray, *, colour: str = "tab:blue", label: str = "feasible set") -> None:
    """Polygon patch plus its vertices as markers (a degenerate set, a point or segment, stays visible)."""
    from matplotlib.patches import Polygon

    ax.add_patch(Polygon(poly, closed=True, facecolor=colour, alpha=0.25, edgecolor=colour, lw=1.2, label=label))
    ax.plot(poly[:, 0], poly[:, 1], "o", color=colour, ms=3, label="_vertices")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.axvline(0.0, color="0.6", lw=0.6)


def _arrow(ax: Axes, tip: FloatArray, colour: str, label: str) -> None:
    # The arrow is for the eye; the tip marker carries the label and the data tests read back.
    ax.annotate(
        "",
        xy=(float(tip[0]), float(tip[1])),
        xytext=(0.0, 0.0),
        arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.5},
    )
    ax.plot([tip[0]], [tip[1]], "o", color=colour, ms=4, label=label)


def fig_feasible_polygons(
    result: ResultLike, times: Sequence[float] | None = None, *, robots: Sequence[OmniRobot] | None = None
) -> Figure:
    """Feasible braking-force polygon with the virtual and brake forces at chosen instants.

    For each instant (the sample nearest to each requested time) and robot, the polygon is
    recomputed from the recorded wheel speeds with
    :func:`passivebot.brakes.feasible_force_polygon` and drawn in the robot frame with the
    robot's virtual force, its allocated brake force (``result.brake_force``) and the brake
    force realised by the applied torques (``J_w^T tau``, eq. 2). The world-frame forces are
    rotated by the robot's recorded yaw.

    Parameters
    ----------
    result : ResultLike
    times : sequence of float, optional
        Instants, s; default three instants at 25 %, 50 % and 75 % of the run.
    robots : sequence of OmniRobot, optional
        Robot layouts; default :func:`robots_of` ``(result)``.

    Returns
    -------
    Figure
        Rows: instants; columns: robots. Patch label ``"feasible set"``; tip markers labelled
        ``"virtual force"``, ``"brake force (allocated)"``, ``"brake force (realised)"``.
    """
    from passivebot.brakes import brake_force_from_torques, feasible_force_polygon

    check_result(result, ("t", "robot_pose", "wheel_speeds", "brake_torques", "virtual_force", "brake_force"))
    t = np.asarray(result.t)
    layouts = tuple(robots) if robots is not None else robots_of(result)
    n = np.asarray(result.robot_pose).shape[1]
    if len(layouts) != n:  # an explicit robots= is checked here; robots_of checks its own
        raise ValueError(f"robots: need {n} layouts, one per robot, got {len(layouts)}")
    if times is None:
        times = [float(t[0] + f * (t[-1] - t[0])) for f in (0.25, 0.5, 0.75)]
    if len(times) == 0:
        raise ValueError("times: need at least one instant, got []")
    for x in times:
        if not (math.isfinite(x) and t[0] <= x <= t[-1]):
            raise ValueError(f"times: {x!r} is outside the run [{t[0]:g}, {t[-1]:g}] s")
    idx = [int(np.argmin(np.abs(t - x))) for x in times]
    fig, axes = new_figure(len(idx), n, panel_size=(3.8, 3.6))
    for row, i in enumerate(idx):
        for k in range(n):
            ax: Axes = axes[row, k]
            robot = layouts[k]
            psi = float(result.robot_pose[i, k, 2])
            poly = feasible_force_polygon(robot, result.wheel_speeds[i, k])
            _draw_polygon(ax, poly)
            fv = _body_from_world(psi, result.virtual_force[i, k])
            fw = _body_from_world(psi, result.brake_force[i, k])
            fr = brake_force_from_torques(robot, result.brake_torques[i, k])
            _arrow(ax, fv, "tab:red", "virtual force")
            _arrow(ax, fw, "tab:green", "brake force (allocated)")
            ax.plot([fr[0]], [fr[1]], "x", color="k", ms=7, label="brake force (realised)")
            pts = np.vstack([poly, fv, fw, fr, np.zeros(2)])
            span = float(np.max(np.abs(pts))) * 1.15 or 1.0
            ax.set_xlim(-span, span)
            ax.set_ylim(-span, span)
            ax.set_aspect("equal")
            ax.set_title(f"robot {k + 1}, t = {t[i]:.2f} s", fontsize="medium")
            ax.set_xlabel("F_x (robot) [N]")
            ax.set_ylabel("F_y (robot) [N]")
    axes[0, 0].legend(loc="lower left", fontsize="x-small")
    fig.suptitle(f"Feasible brake forces, robot frame ({result.controller})")
    return fig


def fig_polygon_atlas(robot: OmniRobot, *, wheel_speed: float = 1.0) -> Figure:
    """The feasible force polygon of every motion type of Table I, and at rest (cf. Figs. 3(b), 5).

    Motion type ``j`` is realised by wheel speeds ``wheel_speed * table1_wheel_signs(k)[j-1]``
    (the polygon depends only on the signs); "at rest" has every wheel still, so every brake
    may hold either way and the polygon is the widest one.

    Parameters
    ----------
    robot : OmniRobot
    wheel_speed : float
        Magnitude of the wheel speeds used to realise each sign pattern, rad/s; must exceed
        ``robot.speed_eps``.

    Returns
    -------
    Figure
        ``2**k + 1`` panels, sharing axes; panel ``j - 1`` is motion type ``j``, the last is at
        rest. Each holds one polygon patch labelled ``"feasible set"``.
    """
    from passivebot.brakes import feasible_force_polygon

    if not (math.isfinite(wheel_speed) and wheel_speed > robot.speed_eps):
        raise ValueError(f"wheel_speed: must be > robot.speed_eps = {robot.speed_eps:g}, got {wheel_speed!r}")
    signs = table1_wheel_signs(robot.n_wheels)
    cases: list[tuple[str, FloatArray]] = [
        (f"type {j + 1}: ({', '.join('+' if s > 0 else '−' for s in row)})", wheel_speed * row.astype(float))
        for j, row in enumerate(signs)
    ]
    cases.append(("at rest", np.zeros(robot.n_wheels)))
    ncols = 3 if len(cases) <= 9 else 4
    nrows = math.ceil(len(cases) / ncols)
    fig, axes = new_figure(nrows, ncols, panel_size=(3.2, 3.2), sharex=True, sharey=True)
    polys = [feasible_force_polygon(robot, w) for _, w in cases]
    span = max(float(np.max(np.abs(p))) for p in polys) * 1.1
    for c, ((title, _), poly) in enumerate(zip(cases, polys, strict=True)):
        ax: Axes = axes[c // ncols, c % ncols]
        _draw_polygon(ax, poly, colour="tab:grey" if title == "at rest" else "tab:blue")
        ax.set_xlim(-span, span)
        ax.set_ylim(-span, span)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize="medium")
    for c in range(len(cases), nrows * ncols):
        axes[c // ncols, c % ncols].set_visible(False)
    for ax in axes[-1, :]:
        ax.set_xlabel("F_x [N]")
    for ax in axes[:, 0]:
        ax.set_ylabel("F_y [N]")
    fig.suptitle(
        f"Zero-moment feasible brake force per motion type, robot frame (τ_max = {robot.max_brake_torque:g} N m)"
    )
    return fig


def polygon_atlas(
    robot: OmniRobot,
    out: str | os.PathLike[str],
    formats: Sequence[str] = ("png", "svg"),
) -> list[Path]:
    """Write :func:`fig_polygon_atlas` of ``robot`` to ``out`` (without suffix); return the paths."""
    return save_figure(fig_polygon_atlas(robot), out, formats)


# --------------------------------------------------------------------------- batches


def plot_comparison(
    results: Mapping[str, ResultLike],
    out_dir: str | os.PathLike[str],
    formats: Sequence[str] = ("png", "svg"),
) -> list[Path]:
    """Write Figs. 10, 11, 12 comparing ``results`` into ``out_dir`` (``fig10_paths.*``, …)."""
    out = Path(out_dir)
    written: list[Path] = []
    written += save_figure(fig_paths(results), out / "fig10_paths", formats)
    written += save_figure(fig_orientation(results), out / "fig11_orientation", formats)
    written += save_figure(fig_orientation_error(results), out / "fig12_orientation_error", formats)
    return written


def plot_result(
    result: ResultLike,
    out_dir: str | os.PathLike[str],
    formats: Sequence[str] = ("png", "svg"),
    *,
    robots: Sequence[OmniRobot] | None = None,
) -> list[Path]:
    """Write every figure of one run into ``out_dir``; return the written paths.

    Figs. 10–12 for this controller alone, the forces, the brake torques and, when the robot
    layouts are known (``robots=`` or :func:`robots_of`), the feasible polygons.
    """
    out = Path(out_dir)
    written = plot_comparison({result.controller: result}, out, formats)
    written += save_figure(fig_forces(result), out / "forces", formats)
    written += save_figure(fig_brake_torques(result), out / "brake_torques", formats)
    try:
        layouts = tuple(robots) if robots is not None else robots_of(result)
    except ValueError:
        layouts = ()
    if layouts:
        written += save_figure(fig_feasible_polygons(result, robots=layouts), out / "feasible_polygons", formats)
    return written
