"""The paper's distributed compensation of the missing virtual moment (eqs. 18–30).

Every function takes object-frame quantities (the ``ob`` frame of eq. 17) for all ``n`` robots,
shape (n, 2), except :func:`world_compensation` (eq. 29) and :func:`final_virtual_force`
(eq. 30), which return to the world frame. ``r_re[i] = -s_i`` points from robot ``i`` to the
representative point; the moment of a force ``F`` at robot ``i`` about that point is
``-cross2(r_re[i], F) = r_y F_x - r_x F_y`` (eqs. 13–14, 21).

Edge cases the paper leaves open (DESIGN.md): a robot with ``|v_i| <= v_eps`` is able (static
friction holds it); a zero virtual force is able; ``sgn(0) = 0``; a robot with ``|r_re| = 0``
takes no share and adds nothing to the denominator of eq. 22; with no able robot with
``|r_re| > 0`` there is no compensation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.control.virtual import _world_frame
from passivebot.errors import check_array, check_mask, check_positive, check_scalar, check_vectors
from passivebot.kinematics import _cross2, check_rotation

__all__ = [
    "cannot_generate",
    "compensation_components",
    "feasibility_angle",
    "final_virtual_force",
    "lever_angle",
    "missing_moment",
    "paper_compensation",
    "share_magnitude",
    "unachievable_force",
    "world_compensation",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def feasibility_angle(velocities: ArrayLike, forces: ArrayLike) -> FloatArray:
    """Angle ``theta_i`` between a robot's velocity and its virtual force (eq. 19).

    .. math:: \\theta_i = \\cos^{-1}\\frac{{}^{ob}\\dot q_{r_i} \\cdot {}^{ob}F_{v_i}}
              {|{}^{ob}\\dot q_{r_i}|\\,|{}^{ob}F_{v_i}|}

    Parameters
    ----------
    velocities, forces : array-like, shape (..., 2)
        Robot velocities (m/s) and virtual forces (N), both in the object frame.

    Returns
    -------
    ndarray, shape (...)
        ``theta_i`` in ``[0, pi]`` rad; NaN where a velocity or a force is zero (the angle is
        undefined; :func:`cannot_generate` treats those robots as able).

    Raises
    ------
    ValueError
        If the inputs are not finite (..., 2) arrays whose leading dimensions broadcast.
    """
    return _feasibility_angle(*check_vectors(("velocities", "forces"), velocities, forces))


def _feasibility_angle(velocities: ArrayLike, forces: ArrayLike) -> FloatArray:
    """Unchecked :func:`feasibility_angle`."""
    v = np.asarray(velocities, dtype=float)
    f = np.asarray(forces, dtype=float)
    den = np.linalg.norm(v, axis=-1) * np.linalg.norm(f, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(v * f, axis=-1) / den
    return np.asarray(np.where(den > 0.0, np.arccos(np.clip(cos, -1.0, 1.0)), np.nan))


def cannot_generate(velocities: ArrayLike, forces: ArrayLike, *, v_eps: float = 0.0) -> BoolArray:
    """The paper's infeasibility test ``theta_i < 90°`` (eq. 18), with DESIGN.md's edge cases.

    ``theta_i < 90°`` is ``cos theta_i > 0``, i.e. ``v_i . F_i > 0`` for non-zero vectors: the
    force would have to accelerate the robot, which a brake cannot do. The sign test is used
    instead of ``arccos`` so that a force exactly across the motion (``theta_i = 90°``) is
    always able, without rounding.

    Parameters
    ----------
    velocities, forces : array-like, shape (..., 2)
        Robot velocities (m/s) and virtual forces (N), object frame.
    v_eps : float, keyword-only
        Speed (m/s) at or below which a robot counts as at rest, hence able.

    Returns
    -------
    ndarray of bool, shape (...)
        True where the robot cannot generate its virtual force.

    Raises
    ------
    ValueError
        If the inputs are not finite (..., 2) arrays whose leading dimensions broadcast, or
        ``v_eps < 0``.
    """
    v, f = check_vectors(("velocities", "forces"), velocities, forces)
    return _cannot_generate(v, f, check_positive("v_eps", v_eps, allow_zero=True))


def _cannot_generate(velocities: ArrayLike, forces: ArrayLike, v_eps: float) -> BoolArray:
    """Unchecked :func:`cannot_generate`."""
    v = np.asarray(velocities, dtype=float)
    f = np.asarray(forces, dtype=float)
    moving = np.linalg.norm(v, axis=-1) > v_eps
    return np.asarray(moving & (np.sum(v * f, axis=-1) > 0.0))


def unachievable_force(forces: ArrayLike, unable: ArrayLike) -> FloatArray:
    """The virtual force a robot cannot make: ``F_i`` if ``theta_i < 90°``, else 0 (eq. 20).

    Parameters
    ----------
    forces : array-like, shape (n, 2)
        Virtual forces, object frame, N.
    unable : array-like of bool, shape (n,)
        Result of :func:`cannot_generate`.

    Returns
    -------
    ndarray, shape (n, 2)
        ``F_i^un``, object frame, N.

    Raises
    ------
    ValueError
        If ``forces`` is not a finite (n, 2) array or ``unable`` not a bool array of shape (n,).
    """
    (f,) = check_robot_arrays(("forces",), forces)
    return _unachievable_force(f, check_mask("unable", unable, f.shape[:1]))


def _unachievable_force(forces: ArrayLike, unable: ArrayLike) -> FloatArray:
    """Unchecked :func:`unachievable_force`."""
    f = np.asarray(forces, dtype=float)
    return np.asarray(np.where(np.asarray(unable, dtype=bool)[..., None], f, 0.0))


def missing_moment(r_re: ArrayLike, unachievable: ArrayLike) -> float:
    """The short of virtual moment about the representative point (eq. 21).

    .. math:: {}^{re}N_v^{un} = \\sum_i (-{}^{ob}r_{re_i} \\times {}^{ob}F^{un}_{v_i})

    Parameters
    ----------
    r_re : array-like, shape (n, 2)
        From each robot to the representative point, object frame, m.
    unachievable : array-like, shape (n, 2)
        ``F_i^un`` of eq. 20, N.

    Returns
    -------
    float
        Missing moment, N m (positive counter-clockwise).

    Raises
    ------
    ValueError
        If the inputs are not finite arrays of the same shape (n, 2).
    """
    return _missing_moment(*check_robot_arrays(("r_re", "unachievable"), r_re, unachievable))


def _missing_moment(r_re: ArrayLike, unachievable: ArrayLike) -> float:
    """Unchecked :func:`missing_moment`."""
    return float(np.sum(-_cross2(r_re, unachievable)))


def share_magnitude(missing: float, r_re: ArrayLike, unable: ArrayLike) -> float:
    """Magnitude of the equal share ``|F_v^*|`` of the missing moment (eqs. 22–23).

    .. math:: |{}^{ob}F_v^*| = \\frac{|{}^{re}N_v^{un}|}{\\sum_i |{}^{ob}r_{re_i}|},\\qquad
              |r_{re_i}| := 0 \\text{ for an unable robot (eq. 23)}

    Every able robot applies a force of this magnitude perpendicular to its lever arm, so the
    able robots together produce ``|N^un|``.

    Parameters
    ----------
    missing : float
        ``N^un`` of eq. 21, N m.
    r_re : array-like, shape (n, 2)
        Lever arms, object frame, m.
    unable : array-like of bool, shape (n,)
        Result of :func:`cannot_generate`.

    Returns
    -------
    float
        ``|F_v^*|`` in N; 0 when no able robot has ``|r_re| > 0`` (no compensation).

    Raises
    ------
    ValueError
        If ``missing`` is not a finite number, ``r_re`` not a finite (n, 2) array or
        ``unable`` not a bool array of shape (n,).
    """
    m = check_scalar("missing", missing)
    (r,) = check_robot_arrays(("r_re",), r_re)
    return _share_magnitude(m, r, check_mask("unable", unable, r.shape[:1]))


def _share_magnitude(missing: float, r_re: ArrayLike, unable: ArrayLike) -> float:
    """Unchecked :func:`share_magnitude`."""
    arms = np.where(np.asarray(unable, dtype=bool), 0.0, np.linalg.norm(np.asarray(r_re, dtype=float), axis=-1))
    den = float(np.sum(arms))
    return abs(float(missing)) / den if den > 0.0 else 0.0


def lever_angle(r_re: ArrayLike) -> FloatArray:
    """``|theta_re_k| = |atan(r_x / r_y)|`` as printed in eq. 28, in ``[0, pi/2]``.

    Geometrically ``atan(r_x / r_y)`` is the angle of the lever arm ``r_re`` measured from the
    object's y axis, so ``(cos|theta_re|, sin|theta_re|) = (|r_y|, |r_x|) / |r_re|``: the
    component magnitudes of the unit vector perpendicular to the lever arm, the direction in
    which a force gives the most moment about the representative point. Eqs. 26–27 then take
    the signs of those components from the robot's own virtual force, not from the missing
    moment. ``r_y = 0`` gives ``pi/2`` (the limit of ``atan(±inf)``); ``r_re = 0`` gives 0 (no
    lever arm; such a robot takes no share).

    Parameters
    ----------
    r_re : array-like, shape (..., 2)
        Lever arms, object frame, m.

    Returns
    -------
    ndarray, shape (...)
        ``|theta_re|``, rad.

    Raises
    ------
    ValueError
        If ``r_re`` is not a finite (..., 2) array.
    """
    return _lever_angle(check_array("r_re", r_re, last=(2,)))


def _lever_angle(r_re: ArrayLike) -> FloatArray:
    """Unchecked :func:`lever_angle`."""
    r = np.asarray(r_re, dtype=float)
    # arctan2(|r_x|, |r_y|) equals |atan(r_x / r_y)| and is defined for r_y = 0.
    return np.asarray(np.arctan2(np.abs(r[..., 0]), np.abs(r[..., 1])))


def compensation_components(share: float, r_re: ArrayLike, forces: ArrayLike, unable: ArrayLike) -> FloatArray:
    """Each robot's compensating force ``F_v^*`` in the object frame (eqs. 24–28).

    For an unable robot (``theta_k < 90°``) both components are 0 (eqs. 24–25); otherwise

    .. math:: f^*_{x_k} = |F_v^*| \\cos|\\theta_{re_k}|\\,\\mathrm{sgn}(f_{vx_k}),\\quad
              f^*_{y_k} = |F_v^*| \\sin|\\theta_{re_k}|\\,\\mathrm{sgn}(f_{vy_k})

    with ``theta_re`` from eq. 28 (:func:`lever_angle`) and ``sgn(0) = 0``. A robot with
    ``|r_re| = 0`` gets 0.

    Parameters
    ----------
    share : float
        ``|F_v^*|`` of eq. 22, N.
    r_re : array-like, shape (n, 2)
        Lever arms, object frame, m.
    forces : array-like, shape (n, 2)
        The robots' own virtual forces (eq. 17), object frame, N.
    unable : array-like of bool, shape (n,)

    Returns
    -------
    ndarray, shape (n, 2)
        ``F_v^*``, object frame, N.

    Raises
    ------
    ValueError
        If ``share`` is not a finite number, ``r_re`` and ``forces`` not finite arrays of the
        same shape (n, 2), or ``unable`` not a bool array of shape (n,).
    """
    sh = check_scalar("share", share)
    r, f = check_robot_arrays(("r_re", "forces"), r_re, forces)
    return _compensation_components(sh, r, f, check_mask("unable", unable, r.shape[:1]))


def _compensation_components(share: float, r_re: ArrayLike, forces: ArrayLike, unable: ArrayLike) -> FloatArray:
    """Unchecked :func:`compensation_components`."""
    r = np.asarray(r_re, dtype=float)
    f = np.asarray(forces, dtype=float)
    th = _lever_angle(r)
    comp = share * np.stack([np.cos(th) * np.sign(f[..., 0]), np.sin(th) * np.sign(f[..., 1])], axis=-1)
    takes = ~np.asarray(unable, dtype=bool) & (np.linalg.norm(r, axis=-1) > 0.0)
    return np.asarray(np.where(takes[..., None], comp, 0.0))


def world_compensation(theta_o: ArrayLike, compensation_obj: ArrayLike) -> FloatArray:
    """``G F_v^* = R(theta_o) ob F_v^*`` (eq. 29).

    Parameters
    ----------
    theta_o : float or array-like
        Object heading, rad.
    compensation_obj : array-like, shape (..., 2)
        ``F_v^*`` in the object frame, N.

    Returns
    -------
    ndarray, shape (..., 2)
        ``F_v^*`` in the world frame, N.

    Raises
    ------
    ValueError
        On a non-finite value or a shape that does not fit
        (:func:`passivebot.control.world_frame`).
    """
    return _world_frame(*check_rotation("theta_o", theta_o, "compensation_obj", compensation_obj))


#: Unchecked :func:`world_compensation`.
_world_compensation = _world_frame


def final_virtual_force(pd_force_world: ArrayLike, compensation_world: ArrayLike) -> FloatArray:
    """Final virtual force: the PD force of eq. 15 plus the compensation (eq. 30).

    Parameters
    ----------
    pd_force_world : array-like, shape (..., 2)
        ``K_p (q_rd - q_r) + K_d (qdot_rd - qdot_r)``, world frame, N.
    compensation_world : array-like, shape (..., 2)
        ``G F_v^*`` of eq. 29, N.

    Returns
    -------
    ndarray, shape (..., 2)
        Final ``G F_v``, N.

    Raises
    ------
    ValueError
        If the inputs are not finite (..., 2) arrays whose leading dimensions broadcast.
    """
    return _final_virtual_force(
        *check_vectors(("pd_force_world", "compensation_world"), pd_force_world, compensation_world)
    )


def _final_virtual_force(pd_force_world: ArrayLike, compensation_world: ArrayLike) -> FloatArray:
    """Unchecked :func:`final_virtual_force`."""
    return np.asarray(np.asarray(pd_force_world, dtype=float) + np.asarray(compensation_world, dtype=float))


def paper_compensation(
    r_re: ArrayLike, velocities: ArrayLike, virtual_forces: ArrayLike, *, v_eps: float = 0.0
) -> FloatArray:
    """Every robot's compensating force ``F_v^*`` by the paper's rule (eqs. 18–28 composed).

    Parameters
    ----------
    r_re : array-like, shape (n, 2)
        From each robot to the representative point, object frame, m.
    velocities : array-like, shape (n, 2)
        Robot velocities, object frame (eq. 17), m/s.
    virtual_forces : array-like, shape (n, 2)
        Virtual forces of eq. 16, object frame (eq. 17), N.
    v_eps : float, keyword-only
        Rest speed, m/s (see :func:`cannot_generate`).

    Returns
    -------
    ndarray, shape (n, 2)
        ``F_v^*`` in the object frame, N; map it to the world with :func:`world_compensation`.

    Raises
    ------
    ValueError
        If the inputs are not finite arrays of the same shape (n, 2), or ``v_eps < 0``.

    Examples
    --------
    Two robots side by side across the motion (Fig. 8), the right one asked to speed up:

    >>> import numpy as np
    >>> r = np.array([[0.0, -0.5], [0.0, 0.5]])      # left robot at s=(0, .5), right at (0, -.5)
    >>> v = np.array([[1.0, 0.0], [1.0, 0.0]])
    >>> f = np.array([[-2.0, 0.0], [2.0, 0.0]])      # left brakes, right should accelerate
    >>> paper_compensation(r, v, f)
    array([[-2.,  0.],
           [ 0.,  0.]])
    """
    return _paper_compensation(*check_compensation_inputs(r_re, velocities, virtual_forces, v_eps))


def _paper_compensation(
    r_re: FloatArray, velocities: FloatArray, virtual_forces: FloatArray, v_eps: float
) -> FloatArray:
    """Unchecked :func:`paper_compensation`."""
    unable, _, share = _missing_moment_share(r_re, velocities, virtual_forces, v_eps)
    return _compensation_components(share, r_re, virtual_forces, unable)


def check_robot_arrays(names: tuple[str, ...], *values: ArrayLike) -> tuple[FloatArray, ...]:
    """One finite array per name, all of the same shape (n, 2): one row per robot."""
    arrays = tuple(check_array(name, value, last=(2,)) for name, value in zip(names, values, strict=True))
    first = arrays[0]
    if first.ndim != 2 or any(a.shape != first.shape for a in arrays):
        if len(arrays) == 1:
            raise ValueError(f"{names[0]}: must have shape (n, 2), got shape {first.shape}")
        shapes = ", ".join(str(a.shape) for a in arrays)
        raise ValueError(f"{', '.join(names)}: must all have shape (n, 2), got {shapes}")
    return arrays


def check_robot_vectors(
    r_re: ArrayLike, velocities: ArrayLike, virtual_forces: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lever arms, velocities and virtual forces, each finite and of the same shape (n, 2)."""
    r, v, f = check_robot_arrays(("r_re", "velocities", "virtual_forces"), r_re, velocities, virtual_forces)
    return r, v, f


def check_compensation_inputs(
    r_re: ArrayLike, velocities: ArrayLike, virtual_forces: ArrayLike, v_eps: float
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """The checked inputs of a compensation rule: :func:`check_robot_vectors` and ``v_eps >= 0``."""
    r, v, f = check_robot_vectors(r_re, velocities, virtual_forces)
    return r, v, f, check_positive("v_eps", v_eps, allow_zero=True)


def _missing_moment_share(
    r_re: FloatArray, velocities: FloatArray, virtual_forces: FloatArray, v_eps: float
) -> tuple[BoolArray, float, float]:
    """The unable robots, the missing moment and its share (eqs. 18–23), inputs unchecked.

    The common first half of :func:`paper_compensation` and of our controller's compensation.

    Returns
    -------
    unable : ndarray of bool, shape (n,)
        Eq. 18.
    n_un : float
        Missing moment, eq. 21.
    share : float
        ``|F_v^*|``, eqs. 22–23.
    """
    unable = _cannot_generate(velocities, virtual_forces, v_eps)
    n_un = float(_missing_moment(r_re, _unachievable_force(virtual_forces, unable)))
    share = float(_share_magnitude(n_un, r_re, unable))
    return unable, n_un, share
