"""Figures and animations of passivebot results (the only place matplotlib is imported).

Matplotlib is imported lazily, inside the drawing functions, and always onto the Agg canvas:
``import passivebot.plotting`` costs nothing and never changes a session's backend.
"""

from passivebot.plotting.animation import ANIMATION_SUFFIXES, animate, ffmpeg_available, render_frames
from passivebot.plotting.figures import (
    FIGURE_FORMATS,
    ResultLike,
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

__all__ = [
    "ANIMATION_SUFFIXES",
    "FIGURE_FORMATS",
    "ResultLike",
    "animate",
    "check_result",
    "ffmpeg_available",
    "fig_brake_torques",
    "fig_feasible_polygons",
    "fig_forces",
    "fig_orientation",
    "fig_orientation_error",
    "fig_paths",
    "fig_polygon_atlas",
    "orientation_error_deg",
    "plot_comparison",
    "plot_result",
    "polygon_atlas",
    "render_frames",
    "robots_of",
    "save_figure",
    "table1_wheel_signs",
]
