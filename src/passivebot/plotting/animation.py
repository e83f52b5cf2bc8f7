"""Animation of a run: the object, the robots, the path and the forces.

Frames are drawn on one Agg figure whose artists are updated in place (fast: no re-layout per
frame) and encoded with imageio: MP4 through imageio-ffmpeg, or GIF (Pillow) when the suffix
asks for it or when ffmpeg is not available.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot.kinematics import OmniRobot, _rot2
from passivebot.plotting.figures import ResultLike, check_result, new_figure, robots_of, scenario_value

__all__ = [
    "ANIMATION_SUFFIXES",
    "animate",
    "ffmpeg_available",
    "frame_indices",
    "human_handle",
    "object_outline",
    "render_frames",
]

FloatArray = NDArray[np.float64]

#: Output suffixes :func:`animate` writes.
ANIMATION_SUFFIXES: tuple[str, ...] = (".mp4", ".gif")

# 8 x 6 in at 96 dpi = 768 x 576 px: both multiples of 16, so ffmpeg needs no resize.
_FIGSIZE_IN = (8.0, 6.0)
_DPI = 96


def ffmpeg_available() -> bool:
    """True when imageio-ffmpeg is installed and finds an ffmpeg executable."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return False
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:
        return False
    return True


def frame_indices(n_samples: int, frames: int) -> NDArray[np.intp]:
    """Sample indices of ``frames`` animation frames spread evenly over ``n_samples`` samples.

    First and last samples are always included. ``frames`` may exceed ``n_samples`` (samples
    then repeat, so the frame count is what was asked for).
    """
    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
        raise ValueError(f"frames: must be an int >= 1, got {frames!r}")
    if n_samples < 1:
        raise ValueError(f"result: has no samples (T = {n_samples})")
    return np.rint(np.linspace(0, n_samples - 1, frames)).astype(np.intp)


def object_outline(result: ResultLike) -> tuple[float, float]:
    """Length and width of the object's rectangle, m, centred on the representative point.

    Taken from the scenario's ``object.size`` when it is given; otherwise the bounding box of
    the attachment points grown by 0.3 m each way (the object at least spans its robots).
    """
    size = scenario_value(result, "object", "size")
    if isinstance(size, Sequence) and len(size) == 2 and all(isinstance(v, int | float) and v > 0 for v in size):
        return float(size[0]), float(size[1])
    att = np.asarray(result.attachments, dtype=float)
    half = np.max(np.abs(att), axis=0) + 0.3
    return float(2 * half[0]), float(2 * half[1])


def human_handle(result: ResultLike) -> FloatArray:
    """The human's handle point, object frame, m, shape (2,); the representative point if unknown."""
    handle = scenario_value(result, "human", "handle")
    if isinstance(handle, Sequence) and len(handle) == 2:
        return np.asarray(handle, dtype=float)
    return np.zeros(2)


def _rectangle(pose: FloatArray, length: float, width: float) -> FloatArray:
    """Corners (4, 2) of the object's rectangle at pose (x, y, theta), world frame."""
    local = 0.5 * np.array([[length, width], [-length, width], [-length, -width], [length, -width]])
    return np.asarray(pose[:2] + local @ _rot2(pose[2]).T)


def _robot_radius(robots: Sequence[OmniRobot] | None) -> float:
    # Drawn through the wheel centres: robots carried close together then do not overlap.
    if not robots:
        return 0.2
    return max(max(r.distances) for r in robots)


def render_frames(
    result: ResultLike,
    frames: int = 120,
    *,
    robots: Sequence[OmniRobot] | None = None,
    force_scale: float | None = None,
    blit: bool = True,
) -> Iterator[NDArray[np.uint8]]:
    """Yield the animation frames as RGB images, shape (576, 768, 3), uint8.

    Parameters
    ----------
    result : ResultLike
    frames : int
        Number of frames, spread evenly over the run (:func:`frame_indices`).
    robots : sequence of OmniRobot, optional
        Robot layouts, for the drawn robot size; default :func:`robots_of` if it finds them.
    force_scale : float, optional
        Arrow length per newton, m/N; default so that the 95th percentile of the forces drawn
        is 0.6 m long.
    blit : bool
        Redraw only the moving artists (fast); False redraws the whole figure every frame.
    """
    from matplotlib.patches import Circle, Polygon

    check_result(
        result,
        ("t", "object_pose", "robot_pose", "human_force", "virtual_force", "brake_force", "path_points", "attachments"),
    )
    idx = frame_indices(len(result.t), frames)
    t = np.asarray(result.t)
    obj = np.asarray(result.object_pose)
    rob = np.asarray(result.robot_pose)
    fh = np.asarray(result.human_force)
    fv = np.asarray(result.virtual_force)
    fw = np.asarray(result.brake_force)
    path = np.asarray(result.path_points)
    n = rob.shape[1]
    if robots is None:
        try:
            robots = robots_of(result)
        except ValueError:
            robots = None
    radius = _robot_radius(robots)
    length, width = object_outline(result)
    # Where the human's force acts, world frame, per sample (T, 2).
    handle_w = obj[:, :2] + np.einsum("tij,j->ti", _rot2(obj[:, 2]), human_handle(result))
    if force_scale is None:
        # The 95th percentile, not the peak: a start-up transient must not shrink every arrow.
        mags = np.concatenate([np.linalg.norm(a, axis=-1).ravel() for a in (fh, fv, fw)])
        typical = float(np.percentile(mags, 95)) if mags.size else 0.0
        force_scale = 0.6 / typical if typical > 0 else 1.0
    elif not (math.isfinite(force_scale) and force_scale > 0):
        raise ValueError(f"force_scale: must be a finite number > 0, got {force_scale!r}")

    fig, axes = new_figure(1, 1)
    fig.set_size_inches(*_FIGSIZE_IN)
    fig.set_dpi(_DPI)
    ax: Any = axes[0, 0]
    reach = 0.5 * math.hypot(length, width) + 0.6
    pts = np.vstack([path, obj[:, :2], rob[:, :, :2].reshape(-1, 2)])
    lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.plot(path[:, 0], path[:, 1], "k--", lw=1.0, label="desired path")
    (trace,) = ax.plot([], [], color="tab:red", lw=1.2, label="representative point")
    body = Polygon(_rectangle(obj[0], length, width), closed=True, facecolor="tan", edgecolor="saddlebrown", alpha=0.6)
    ax.add_patch(body)
    circles, ticks = [], []
    for k in range(n):
        c = Circle((rob[0, k, 0], rob[0, k, 1]), radius, facecolor="white", edgecolor="tab:blue", lw=1.5)
        ax.add_patch(c)
        circles.append(c)
        (tick,) = ax.plot([], [], color="tab:blue", lw=2.0)
        ticks.append(tick)
    quiver_kw: dict[str, Any] = {
        "angles": "xy",
        "scale_units": "xy",
        "scale": 1.0 / force_scale,
        "width": 0.004,
    }
    zeros1, zeros_n = np.zeros(1), np.zeros(n)
    q_h = ax.quiver(handle_w[:1, 0], handle_w[:1, 1], zeros1, zeros1, color="tab:red", label="human", **quiver_kw)
    q_v = ax.quiver(rob[0, :, 0], rob[0, :, 1], zeros_n, zeros_n, color="tab:purple", label="virtual", **quiver_kw)
    q_w = ax.quiver(rob[0, :, 0], rob[0, :, 1], zeros_n, zeros_n, color="tab:green", label="brake", **quiver_kw)
    ax.legend(loc="upper left", fontsize="small")
    clock = ax.text(0.98, 0.02, "", transform=ax.transAxes, ha="right", va="bottom", fontsize="medium")
    ax.set_title(f"{result.controller}")
    moving: list[Any] = [body, trace, *circles, *ticks, q_h, q_v, q_w, clock]
    canvas: Any = fig.canvas
    if blit:
        # Blitting: draw the still parts once, then per frame restore them and draw only what
        # moves (several times faster than a full redraw).
        for a in moving:
            a.set_animated(True)
    canvas.draw()  # fixes the layout once
    background = canvas.copy_from_bbox(fig.bbox) if blit else None

    for frame_no, i in enumerate(idx):
        body.set_xy(_rectangle(obj[i], length, width))
        trace.set_data(obj[: i + 1, 0], obj[: i + 1, 1])
        for k in range(n):
            x, y, psi = rob[i, k]
            circles[k].set_center((x, y))
            ticks[k].set_data([x, x + radius * math.cos(psi)], [y, y + radius * math.sin(psi)])
        q_h.set_offsets(handle_w[i : i + 1])
        q_h.set_UVC(fh[i : i + 1, 0], fh[i : i + 1, 1])
        for q, f in ((q_v, fv), (q_w, fw)):
            q.set_offsets(rob[i, :, :2])
            q.set_UVC(f[i, :, 0], f[i, :, 1])
        # The clock also keeps consecutive frames distinct, so GIF encoders do not merge them.
        clock.set_text(f"t = {t[i]:6.2f} s   frame {frame_no + 1}/{len(idx)}")
        if blit:
            canvas.restore_region(background)
            for a in moving:
                ax.draw_artist(a)
        else:
            canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
        yield np.array(rgba[..., :3])


def animate(
    result: ResultLike,
    out: str | os.PathLike[str],
    *,
    frames: int = 120,
    fps: float = 20.0,
    robots: Sequence[OmniRobot] | None = None,
    force_scale: float | None = None,
) -> Path:
    """Write an animation of ``result`` to ``out`` (``.mp4`` or ``.gif``); return the path written.

    An ``.mp4`` is encoded with ffmpeg (H.264, yuv420p); when ffmpeg is unavailable the
    animation is written as a GIF next to it (same name, ``.gif``) with a warning, and that
    path is returned. The file appears atomically (temporary name, then :func:`os.replace`).

    Parameters
    ----------
    result : ResultLike
    out : path-like
        Output file; the suffix picks the format.
    frames : int
        Number of frames (the whole run is spread over them).
    fps : float
        Frames per second of the output.
    robots, force_scale
        As in :func:`render_frames`.

    Raises
    ------
    ValueError
        On an unsupported suffix, or a bad ``frames`` / ``fps``.
    """
    target = Path(out)
    suffix = target.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise ValueError(f"out: suffix must be one of {', '.join(ANIMATION_SUFFIXES)}, got {target.suffix!r}")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be a finite number > 0, got {fps!r}")
    frame_indices(len(result.t), frames)  # validate before any drawing
    if suffix == ".mp4" and not ffmpeg_available():
        warnings.warn(f"ffmpeg is not available; writing a GIF instead of {target}", RuntimeWarning, stacklevel=2)
        target, suffix = target.with_suffix(".gif"), ".gif"
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.stem}.{os.getpid()}.tmp{suffix}")
    images = render_frames(result, frames, robots=robots, force_scale=force_scale)
    try:
        if suffix == ".mp4":
            import imageio.v2 as iio2

            with iio2.get_writer(
                tmp,
                format="FFMPEG",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=16,
                ffmpeg_log_level="error",
            ) as writer:
                for img in images:
                    writer.append_data(img)  # type: ignore[attr-defined]
        else:
            from PIL import Image

            # Quantise as we go: a palette frame is a third of an RGB one in memory.
            pal = [Image.fromarray(img).quantize(colors=255, method=Image.Quantize.MEDIANCUT) for img in images]
            # Pillow takes the frame duration in ms; loop=0 repeats forever.
            pal[0].save(tmp, format="GIF", save_all=True, append_images=pal[1:], duration=1000.0 / fps, loop=0)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target
