"""Our controller: the paper's share with the missing moment's sign, kept on the exact polygon.

Two changes to Section IV, each measured (see the report and ``tests/test_control_closed_loop.py``):

1. **The sign of the compensation** (:func:`signed_compensation`). Eqs. 26–27 take the signs of
   the compensation's components from the receiving robot's own virtual force, not from the
   missing moment, so the compensation can add moment of the wrong sign. Measured on the paper
   path, from robot 0's estimate at every control step with a missing moment: side by side
   (Fig. 8) the paper's compensation has the right sign 99.7 % of the time (wrong 0.3 %); one
   behind the other, right 15 %, wrong 10 %, and 75 % none at all (both robots unable, which
   no sharing rule can fix: there the realisation below does the work). We keep the paper's
   test (eqs. 18–20), missing moment (eq. 21) and equal share (eqs. 22–23), and push every
   able robot perpendicular to its lever arm (the direction whose component magnitudes eq. 28
   gives) with the sign of the missing moment, so the able robots together give exactly
   ``N_un``.
2. **The realisation** (:func:`moment_weighted_projection`). Each robot knows its own exact
   feasible polygon (its own wheel speeds). Eq. 10 takes the polygon point nearest to the
   virtual force, which trades moment about the representative point for force as readily as
   anything else; we take the nearest point in a metric that counts the error along the
   robot's moment arm ``1 + moment_priority`` times, so a robot keeps the moment the plan gives
   it when its polygon allows. This uses the robot's remaining brake capacity, the paper's own
   future work, without knowing the other robots' yaw (which no robot can observe).

Measured on the paper scenario (1 ms plant, 5 ms control, a human pushing along the object's
axis for 0.3 m/s): side by side the rms heading error falls from 1.00° (paper) to 0.93° with 6 %
less human work; one behind the other from 1.63° to 1.11° for 2.4 % more human work (turning
that arrangement takes lateral force from rolling wheels, which costs braking; the README's
table of variants, ``tools/controller_variants.py``, shows the same in five perturbed runs).
A first design (the part of each force a brake can give under a half-plane model, shares by
capacity) was measured worse than the paper one behind the other, and is not shipped.

3. **Diagnosed brake faults** (:attr:`CapacityController.fault_rule`). A failed brake is
   declared in the shared plan (``Plan.faults``; no messages between robots). Shipped:
   ``"gated"`` (below), the one rule never worse than undiagnosed on the 48 cases measured
   (the 24 of the matrix with the fault from t = 0, and again from t = 5 s). Measured on the
   same 48 and selectable: ``"integral"``, which infers the missing moment from the object's
   response instead of predicting it (the moment the failed robot loses depends on its yaw,
   which the others cannot observe): while a diagnosed fault is in force, every robot adds to
   its desired moment a heading integral that builds up whatever moment is missing from its
   effect on the heading:

   ``M_I = K_I * integral of e_theta dt``, ``e_theta = theta_d - theta_o_hat`` (desired minus
   estimated heading), ``K_I = K_theta / T_i``, ``K_theta = k_p sum_i |s_i|^2``,
   ``T_i = 4 k_d / k_p``.

   ``K_theta`` is the rotational stiffness the PD of eq. 16 gives the object (a turn by
   ``delta theta`` moves robot ``i`` by ``|s_i| delta theta``); ``T_i`` is four times the PD's
   own time constant ``k_d / k_p`` (0.4 s in the scenarios, so 1.6 s: the integral does not
   fight the PD's transient yet builds within one bend of the 20 s path; the usual PID rule
   ``T_i = 4 T_d``). ``M_I`` is shared like ``N_un`` (eqs. 22–23) by the robots without a fault
   with a lever arm, each along its ``p_k / |p_k|``, and realised by their own brakes through
   :func:`moment_weighted_projection`; the failed robot takes none. Anti-windup: ``|M_I|`` is
   clamped at ``sum_j |F_v_j| |p_j|`` over the failed robots (never more than their whole
   virtual force could give about the representative point); a robot does not integrate
   while the object moves slower than 0.05 m/s (a brake makes no moment without motion) or
   while its own brakes fell short of its moment at the last step in the direction the error
   asks for (conditional integration on its own polygon, which it knows exactly), and then
   ``M_I`` leaks with time constant ``T_i``. Each robot integrates its own estimate, so no
   message is needed. Without a diagnosed fault nothing changes (the same bits,
   ``tests/test_faults.py``); the compiled step leaves every step from the fault's time to this
   Python code (:meth:`CapacityController.acted_faults`), so results do not depend on numba.

   Measured on 24 cases (``tools/fault_table.py --matrix``: 5 ms plant and control; wheel 0,
   1, 2 of one robot stuck at 0 or at 2 N m from t = 0: robot 0 side by side (``paper``) and
   in front (``paper-inline``), the front robot 0 and the rear robot 2 of ``three-robots``);
   rms heading error in degrees for wheels 0 / 1 / 2, x = not finished:

   =====================  =========================  ========================  ==========================
   case                   undiagnosed                gated (shipped)           integral
   =====================  =========================  ========================  ==========================
   paper, at 0            1.15 / 1.34 / 4.07         1.16 / 1.31 / 4.07        1.22 / 1.88 / 3.82
   paper, 2 N m           1.11 / 0.94 / 1.12         1.11 / 0.94 / 1.12        1.04 / 0.92 / 1.00
   inline, at 0           41.3x / 44.1x / 21.5       17.0x / 28.2x / 6.79      24.7x / 19.1x / 4.05
   inline, 2 N m          1.10 / 1.00 / 1.11         1.10 / 1.00 / 1.11        0.94 / 0.99 / 1.13
   three, front, at 0     6.66 / 3.98 / 1.42         6.66 / 3.98 / 1.42        8.49 / 3.35 / 1.32
   three, front, 2 N m    1.11 / 1.16 / 1.30         1.11 / 1.16 / 1.30        1.11 / 1.15 / 1.30
   three, rear, at 0      3.51 / 17.4 / 3.48         3.51 / 17.4 / 3.48        1.40 / 1.29 / 1.41
   three, rear, 2 N m     2.33 / 2.49 / 1.69         2.33 / 2.49 / 1.69        0.86 / 0.92 / 1.39
   =====================  =========================  ========================  ==========================

   Against undiagnosed (5 % either way counts as no change) the integral gains in 15 cases,
   hurts in 3 and makes none that finished fail: the rear robot of three failing (the front
   robot, on a 0.9 m arm, takes the moment: 3.51° -> 1.40°, 17.4° -> 1.29°, 2.33° -> 0.86°), the
   inline wheel 2 (21.5° -> 4.05°, gated 6.79°), and small gains at 2 N m. It hurts side by side
   with wheel 0 and 1 released (1.15° -> 1.22°, 1.34° -> 1.88°; one healthy robot on a 0.25 m
   arm, not analysed further) and the three-robot front wheel 0 (6.66° -> 8.49°; traced: on the
   bend the rear robot's brakes fall short of its moment for seconds, so its integral is held
   and leaks, then rises to about 58 N m within a second once they can follow, while the error
   peaks near 17°; 3.8 -> 7.3 cm rms position error, human work 91 -> 100 J). In the two inline
   cases lost either way the object strays further (39 -> 76 cm, 42 -> 81 cm; human work 33 ->
   53 J and 45 J); where it gains it mostly saves work too (three rear wheel 1 at 0: 98 -> 66
   J). Against ``gated`` it is better in 14 cases and worse in 4 (these three and inline wheel
   0, lost either way, 17.0x -> 24.7x). ``T_i`` was chosen before any run and kept for every
   case (the same ratio serves every arrangement because ``K_theta`` scales with the plan's
   geometry); the anti-windup was shaped on 8 of the 24 cases (paper wheels 0, 2 at 0; inline
   wheels 0, 2 at 0; three front wheels 0, 1 at 0; three rear wheel 1 at 0 and wheel 0 at 2 N m:
   the variants below), the other 16 were first run with the final rule. A slower integral,
   ``T_i = 10 k_d / k_p`` (4 s), measured on the same matrix gains in 11 and hurts in 2 (paper
   wheel 1 at 0 1.52°, three front wheel 0 at 0 7.84°), none failing, but gives up part of the
   largest gain (inline wheel 2 8.20°, wheels 0 / 1 27.3x / 21.0x; three rear at 0 1.30 / 1.36 /
   1.63, about the same), so it is not shipped; a faster one, ``T_i = 2 k_d / k_p`` (0.8 s),
   gains in 16 and hurts in 2 but one of them by 3x (paper wheel 1 at 0 1.34° -> 4.13°; paper at
   0 1.28 / 4.13 / 1.28, three front at 0 5.49 / 3.25 / 1.29, inline at 0 27.4x / 18.9x / 6.42),
   so it is not shipped either: 4 sits between a large loss and lost gains.

   Held-out check (``tools/fault_table.py --matrix --at 5``: the same 24 cases with the fault
   from t = 5 s, after the start's 3-5° heading offset has settled; run only after the rule
   and gains were fixed):

   =====================  =========================  ========================  ==========================
   case (from t = 5 s)    undiagnosed                gated (shipped)           integral
   =====================  =========================  ========================  ==========================
   paper, at 0            1.24 / 1.70 / 1.23         1.24 / 1.71 / 1.22        1.30 / 1.76 / 1.29
   paper, 2 N m           1.06 / 0.94 / 1.06         1.06 / 0.94 / 1.06        1.03 / 0.93 / 1.04
   inline, at 0           4.93 / 38.1x / 3.68        2.23 / 22.3x / 1.15       2.68 / 12.3x / 1.80
   inline, 2 N m          1.50 / 1.00 / 0.96         1.50 / 1.00 / 0.96        1.34 / 0.98 / 0.97
   three, front, at 0     1.80 / 4.86 / 5.49         1.80 / 4.86 / 5.49        1.72 / 4.86 / 4.16
   three, front, 2 N m    1.63 / 1.15 / 1.12         1.63 / 1.15 / 1.12        1.64 / 1.15 / 1.12
   three, rear, at 0      3.61 / 3.49 / 3.82         3.61 / 3.49 / 3.82        4.73 / 4.70 / 4.98
   three, rear, 2 N m     0.79 / 0.83 / 2.23         0.79 / 0.83 / 2.23        0.79 / 0.70 / 1.70
   =====================  =========================  ========================  ==========================

   Here the integral gains in 7 and hurts in 5, none failing; against ``gated`` it is better in
   5 and worse in 7 (gated keeps more of the inline gain: wheel 2 1.15° against 1.80°). The
   three-robot rear rows that gained most from t = 0 now lose about 30 % (3.49° -> 4.70°;
   traced: on the bend after s = 2.6 m the front robot realises the integral's moment, up to
   30 N m, while the heading error still grows to 14°): part of the t = 0 gain there is the
   integral removing the initial heading offset, not the fault's moment. The gain that holds in
   both is the two-robot inline one and the small ones at 2 N m. So the integral is not the
   default: over the 48 cases it gains in 22 and hurts in 8 (by up to 30 %), where ``gated``
   gains in 6 (the two-robot inline cases: from t = 0 wheel 2 21.5° -> 6.79° and the two lost
   ones less lost, 41.3x -> 17.0x and 44.1x -> 28.2x; from t = 5 s wheel 0 4.93° -> 2.23°, wheel
   2 3.68° -> 1.15°, and the lost wheel 1 38.1x -> 22.3x) and hurts in none. A fault response
   that is never worse than doing nothing is the one to ship; the integral is the one to study.

   ``"gated"`` (the default): with two robots and a brake that gives
   nothing (stuck at 0), the robots without a fault share the moment of the failed robot's
   virtual force (:func:`fault_compensation`); every other diagnosed fault runs exactly as
   undiagnosed. ``"share"`` (that for every fault, measured on the same matrix: wheels 0 / 1 /
   2; paper at 0 1.16 / 1.31 / 4.07, at 2 N m 1.11 / 0.94 / 1.12; inline at 0 17.0x / 28.2x /
   6.79, at 2 N m 0.95 / 1.55 / 1.25; three front at 0 16.2x / 15.3x / 1.65, at 2 N m 1.09 /
   1.54 / 1.66; three rear at 0 12.5x / 30.7x / 4.25, at 2 N m 0.87 / 2.48 / 1.49) gains in 6,
   hurts in 10 and makes 4 that finished fail: with three robots the healthy robots' own PD
   terms already steer the pose, so the take-over double counts, and a brake stuck at 2 N m
   still brakes, so giving its whole moment away over-corrects. The integral has neither
   problem: it answers only the heading error that is left. ``"gated-integral"`` (gated's
   share and the integral, measured on the matrix: it differs from the integral only with two
   robots and a brake at 0: paper 1.20 / 1.74 / 3.82, inline 8.64x / 20.4x / 9.82) gains in
   15 and hurts in 2, but loses half the gain of the one inline case that finishes (4.05° ->
   9.82°) and costs human work in the lost ones (33 -> 70 J), so it is selectable, not shipped.

   Integral variants measured and not shipped (cases named by arrangement, wheel, level):
   integrating while some healthy robot passes eq. 18 and sharing among those only, clamped at
   the failed robots' brake capacity and without the speed gate, wound up while the object
   stood (the robots at rest pass eq. 18 and hold it): three rear wheel 0 at 2 N m 2.33° ->
   8.11x, three front wheel 0 at 0 6.66° -> 9.84x (and inline wheel 2 4.51°, three rear wheel 1
   1.61°); with the speed gate and the force clamp it no longer failed but the healthy robots
   were mostly "unable" on the bends, so it hardly integrated (three rear wheel 1 19.6°,
   inline wheel 2 4.53°, three front wheel 0 7.01°).

   ``steer`` (measured, not shipped; ``"steer"``, ``"steer-share"``, ``"steer-residual"``
   select it): the failed robot, which knows its own fault and its yaw, realises its force on
   the polygon its live brakes give and turns its body about the free joint so that polygon
   faces the force it needs. With wheel ``i`` released a PRP brakes with zero moment only
   along that wheel's radius, against the motion's component along it, and only while the
   motion is within 60° of it (the two live wheels then turn opposite ways): a segment that
   turns with the body (``tests/test_faults.py``). The robot picks, among 72 yaws, the one at
   which that segment best gives its force in the metric of the realisation (a cost for
   turning away), and brakes one turning live wheel up to 2 N m harder to turn there (a
   moment, which the joint does not pass). It gains in 4 of 24 cases (paper wheel 2 at 0:
   4.07° -> 2.62°; three-robots rear wheel 1 at 0: 17.4° -> 3.80°; two lost inline cases less
   lost) and makes 19 fail that finished undiagnosed: a lateral force comes only with a
   braking component (the segment is at most 60° from the motion), whose moment the
   realisation weighs most, so the best yaw often gives nearly nothing; a brake only
   dissipates, so a turn needs a wheel turning the right way (at the 60° edge the wheel that
   would turn the robot back is at rest and the robot pivots on it) and the robot spends long
   spells at the wrong yaw; and the turning torques brake the object (human work up to 168 J
   against 59-98 J undiagnosed). A first version (the turning torque on any allowed wheel, up
   to 7.5 N m) stopped the object (paper wheel 0: 31°).
   ``steer-residual`` (the others share only the moment the failed robot cannot make at its
   best yaw, which they compute from the plan and their estimate of its velocity): paper
   wheel 0 at 0 3.88°, at 2 N m 12.0° (not finished); not measured further.

   Earlier alternatives, measured and not shipped (paper, robot 0 wheel 0 at 0 unless said;
   undiagnosed -> diagnosed):

   - the failed robot realising its force on the polygon its remaining brakes really give
     (``"realise"``, eq. 3's box with the failed wheel's bounds fixed, no steering): 1.15° ->
     2.27°, the robot can then push only along one line;
   - the others taking over the failed robot's whole wrench (force and moment, minimum-norm):
     1.15° -> 112° (the object is lost); three robots in a row, front robot with all brakes
     released: 5.99° -> 7.23°; rear robot: 2.12° -> 1.52°;
   - its force only: 5.99° -> 5.75° and 2.12° -> 2.46°; its moment only (left out of
     ``N_un``): 5.99° -> 15.8° (not finished), paper wheel 0: 1.15° -> 3.80°;
   - the failed robot using its live brakes without the zero-moment constraint (its best
     force, the moment spinning it about its joint): paper robot 1 wheel 2 1.19° -> 1.01°,
     but robot 0 wheel 0 1.15° -> 1.51° and wheel 1 1.34° -> 1.52°;
   - predicting the failed wheel's loss assuming the robot aligned with the object: 3.16°.

   No rule gains in every case: with two robots the one left cannot brake for both (a whole
   robot's failure is lost with every controller: 94° undiagnosed, 59-90° with each
   feed-forward rule; the integral cannot make a moment the brakes cannot give either), and
   with three the two healthy robots' own PD terms already steer the object's pose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.brakes import _convex_hull, _force_map, _slice_vertices, _zero_moment_map, feasible_force_polygon
from passivebot.control.controllers import ControlOutput, RobotController, _readonly
from passivebot.control.estimation import ObjectEstimate
from passivebot.control.paper import _cannot_generate, _missing_moment_share, check_compensation_inputs
from passivebot.control.plan import DiagnosedFault, Plan, Reference
from passivebot.control.virtual import _object_frame, _world_frame
from passivebot.errors import check_array
from passivebot.kinematics import OmniRobot, _body_from_world, _world_from_body
from passivebot.observation import RobotObservation

__all__ = [
    "CapacityController",
    "fault_compensation",
    "moment_arm",
    "moment_preserving_projection",
    "moment_weighted_projection",
    "signed_compensation",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def moment_arm(r_re: ArrayLike) -> FloatArray:
    """``p_i = (r_y, -r_x)``: the moment of ``F`` at robot ``i`` is ``F . p_i = -r_re x F`` (eq. 14).

    Parameters
    ----------
    r_re : array-like, shape (..., 2)
        From each robot to the representative point, m.

    Returns
    -------
    ndarray, shape (..., 2)
        ``p_i`` in the same frame, m.

    Raises
    ------
    ValueError
        If ``r_re`` is not a finite (..., 2) array.
    """
    return _moment_arm(check_array("r_re", r_re, last=(2,)))


def _moment_arm(r_re: ArrayLike) -> FloatArray:
    """Unchecked :func:`moment_arm`."""
    r = np.asarray(r_re, dtype=float)
    return np.stack([r[..., 1], -r[..., 0]], axis=-1)


def signed_compensation(
    r_re: ArrayLike, velocities: ArrayLike, virtual_forces: ArrayLike, *, v_eps: float = 0.0
) -> FloatArray:
    """Each robot's compensating force: the paper's share, with the missing moment's sign.

    Eqs. 18–23 as in the paper (who cannot generate its force, the missing moment ``N_un``, the
    share ``|F_v^*| = |N_un| / sum |r_re_i|`` over the able robots); then every able robot with
    ``|r_re| > 0`` pushes ``sgn(N_un) |F_v^*| p_k / |p_k|`` (:func:`moment_arm`), perpendicular
    to its lever arm, instead of eqs. 26–27's signs from its own virtual force. The moments add
    up to ``N_un`` exactly whenever some able robot has a lever arm.

    Parameters
    ----------
    r_re, velocities, virtual_forces : array-like, shape (n, 2)
        Lever arms (m), robot velocities (m/s) and virtual forces of eq. 16 (N), object frame.
    v_eps : float, keyword-only
        Rest speed, m/s (see :func:`passivebot.control.paper.cannot_generate`).

    Returns
    -------
    ndarray, shape (n, 2)
        Compensation, object frame, N.

    Raises
    ------
    ValueError
        If the inputs are not finite arrays of the same shape (n, 2), or ``v_eps < 0``.
    """
    return _signed_compensation(*check_compensation_inputs(r_re, velocities, virtual_forces, v_eps))


def _signed_compensation(r: FloatArray, velocities: FloatArray, virtual_forces: FloatArray, v_eps: float) -> FloatArray:
    """Unchecked :func:`signed_compensation`."""
    unable, n_un, share = _missing_moment_share(r, velocities, virtual_forces, v_eps)
    p = _moment_arm(r)
    arm = np.linalg.norm(p, axis=-1)
    takes = ~unable & (arm > 0.0)
    unit = p / np.where(arm > 0.0, arm, 1.0)[..., None]
    return np.asarray(np.where(takes[..., None], (share * math.copysign(1.0, n_un) if n_un else 0.0) * unit, 0.0))


def fault_compensation(
    r_re: ArrayLike,
    velocities: ArrayLike,
    virtual_forces: ArrayLike,
    faulty: Sequence[int],
    *,
    v_eps: float = 0.0,
) -> FloatArray:
    """Each robot's share of the moment that robots with a diagnosed brake failure no longer make.

    Every robot runs this on its own estimate, so all agree without messages: the fault is
    declared in the shared plan. A robot ``j`` with a failed brake is counted as unable (eq. 18
    false) for its whole virtual force: which part of ``F_v_j`` its remaining brakes can still
    give depends on its yaw, which no other robot observes (the free joints let it turn by
    over 90° on the paper path), so the plan assumes none. Its moment ``m_j = F_v_j . p_j``
    (:func:`moment_arm`, eq. 21's term) is shared like ``N_un`` in :func:`signed_compensation`
    by the robots without a fault that pass eq. 18: ``(sum m_j) / sum |p_k|`` along ``p_k``.
    A faulty robot already unable by eq. 18 is in ``N_un`` and is not counted twice.

    Parameters
    ----------
    r_re, velocities, virtual_forces : array-like, shape (n, 2)
        Lever arms (m), robot velocities (m/s) and virtual forces of eq. 16 (N), object frame.
    faulty : sequence of int
        Robots with a brake failure in force now.
    v_eps : float, keyword-only
        Rest speed of eq. 18, m/s.

    Returns
    -------
    ndarray, shape (n, 2)
        Compensation to add, object frame, N (zero without a fault).

    Raises
    ------
    ValueError
        If the inputs are not finite arrays of the same shape (n, 2), ``v_eps < 0``, or a
        faulty index is not a robot.
    """
    r, v, f, eps = check_compensation_inputs(r_re, velocities, virtual_forces, v_eps)
    n = r.shape[0]
    failed = np.zeros(n, dtype=bool)
    for j in faulty:
        if not 0 <= int(j) < n:
            raise ValueError(f"faulty: robot indices must lie in [0, {n}), got {j!r}")
        failed[int(j)] = True
    p = _moment_arm(r)
    unable = np.asarray(_cannot_generate(v, f, eps), dtype=bool)
    counted = failed & ~unable
    missing = float(np.sum(np.einsum("ij,ij->i", f, p)[counted]))
    return _share_missing(missing, p, failed, unable)


def _share_missing(missing: float, p: FloatArray, failed: BoolArray, unable: BoolArray) -> FloatArray:
    """The moment ``missing`` shared like ``N_un`` (eqs. 22–23) by the robots that can take it:
    neither failed nor unable (eq. 18), with a non-zero moment arm; each along its ``p / |p|``."""
    arm = np.linalg.norm(p, axis=-1)
    takes = ~failed & ~unable & (arm > 0.0)
    total = float(arm[takes].sum())
    if missing == 0.0 or total == 0.0:
        return np.zeros((p.shape[0], 2))
    unit = p / np.where(arm > 0.0, arm, 1.0)[..., None]
    return np.asarray(np.where(takes[..., None], (missing / total) * unit, 0.0))


def _nearest_on_polygon(poly: FloatArray, target: FloatArray) -> FloatArray:
    """Nearest point of a convex CCW polygon (m >= 1 vertices) to ``target``."""
    m = len(poly)
    if m == 1:
        return poly[0].copy()
    if m >= 3:
        edges = np.roll(poly, -1, axis=0) - poly
        if np.all(edges[:, 0] * (target[1] - poly[:, 1]) - edges[:, 1] * (target[0] - poly[:, 0]) >= 0.0):
            return target.copy()
    best, best_d = poly[0].copy(), math.inf
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        e = b - a
        ee = float(e @ e)
        t = 0.0 if ee == 0.0 else min(max(float((target - a) @ e) / ee, 0.0), 1.0)
        q = a + t * e
        dist = float((target - q) @ (target - q))
        if dist < best_d:
            best, best_d = q, dist
    return best


def moment_preserving_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike) -> FloatArray:
    """The point of a convex polygon that keeps the target's moment ``target . arm``.

    Among the polygon's points ``F`` with ``F . arm`` closest to ``target . arm`` (equal when
    the polygon reaches that moment), the one nearest to ``target``. With a zero arm it is the
    plain nearest point (eq. 10's rule).

    Parameters
    ----------
    polygon : array-like, shape (m, 2)
        Convex polygon, counter-clockwise vertices (m = 1 point, m = 2 segment allowed), N.
    target : array-like, shape (2,)
        Planned force, N.
    arm : array-like, shape (2,)
        Moment arm ``p`` (:func:`moment_arm`) in the polygon's frame, m.

    Returns
    -------
    ndarray, shape (2,)
        A point of the polygon, N.

    Raises
    ------
    ValueError
        If the inputs are not finite arrays of the shapes above (:func:`check_projection`).
    """
    return _moment_preserving_projection(*check_projection(polygon, target, arm))


def check_projection(
    polygon: ArrayLike, target: ArrayLike, arm: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A polygon (m >= 1, 2), a target (2,) and an arm (2,), each finite."""
    poly = check_array("polygon", polygon, last=(2,))
    if poly.ndim != 2 or len(poly) == 0:
        raise ValueError(f"polygon: must have shape (m, 2) with m >= 1, got shape {poly.shape}")
    x = check_array("target", target, last=(2,))
    p = check_array("arm", arm, last=(2,))
    for name, a in (("target", x), ("arm", p)):
        if a.shape != (2,):
            raise ValueError(f"{name}: must have shape (2,), got shape {a.shape}")
    return poly, x, p


def _moment_preserving_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike) -> FloatArray:
    """Unchecked :func:`moment_preserving_projection`."""
    poly = np.asarray(polygon, dtype=float).reshape(-1, 2)
    x = np.asarray(target, dtype=float)
    p = np.asarray(arm, dtype=float)
    pn = float(np.hypot(p[0], p[1]))
    if len(poly) == 1 or pn == 0.0:
        return _nearest_on_polygon(poly, x)
    u = p / pn
    w = np.array([-u[1], u[0]])
    vals = poly @ u
    level = min(max(float(x @ u), float(vals.min())), float(vals.max()))
    lams: list[float] = []
    nxt = np.roll(poly, -1, axis=0)
    for a, b, fa, fb in zip(poly, nxt, vals - level, np.roll(vals, -1) - level, strict=True):
        if fa == 0.0:
            lams.append(float(a @ w))
        elif fa * fb < 0.0:
            lams.append(float((a + (b - a) * (fa / (fa - fb))) @ w))
    lam = min(max(float(x @ w), min(lams)), max(lams))
    return np.asarray(level * u + lam * w)


def moment_weighted_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike, priority: float) -> FloatArray:
    """The polygon point nearest to ``target`` in the metric ``I + priority u u^T``, ``u = arm/|arm|``.

    The force error along the moment arm (the part that changes the moment about the
    representative point) counts ``1 + priority`` times: ``priority = 0`` is eq. 10's nearest
    point, ``priority = inf`` is :func:`moment_preserving_projection`.

    Parameters
    ----------
    polygon : array-like, shape (m, 2)
        Convex polygon, counter-clockwise vertices, N.
    target : array-like, shape (2,)
        Planned force, N.
    arm : array-like, shape (2,)
        Moment arm (:func:`moment_arm`) in the polygon's frame, m.
    priority : float
        ``>= 0``, dimensionless.

    Returns
    -------
    ndarray, shape (2,)

    Raises
    ------
    ValueError
        If the arrays are not finite arrays of the shapes above, or ``priority`` is not a
        number ``>= 0`` (``inf`` allowed).
    """
    poly, x, p = check_projection(polygon, target, arm)
    try:
        rho = float(priority)
    except (TypeError, ValueError):
        rho = math.nan
    if not rho >= 0.0:  # also NaN
        raise ValueError(f"priority: must be a number >= 0 (inf allowed), got {priority!r}")
    return _moment_weighted_projection(poly, x, p, rho)


def _moment_weighted_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike, priority: float) -> FloatArray:
    """Unchecked :func:`moment_weighted_projection`."""
    p = np.asarray(arm, dtype=float)
    pn = float(np.hypot(p[0], p[1]))
    if math.isinf(priority):
        return _moment_preserving_projection(polygon, target, arm)
    poly = np.asarray(polygon, dtype=float).reshape(-1, 2)
    x = np.asarray(target, dtype=float)
    if pn == 0.0 or priority == 0.0:
        return _nearest_on_polygon(poly, x)
    u = p / pn
    # S = (I + priority u u^T)^(1/2) maps the metric to the Euclidean one; a linear map with
    # det > 0 keeps the polygon convex and counter-clockwise.
    g = math.sqrt(1.0 + priority) - 1.0
    S = np.eye(2) + g * np.outer(u, u)
    S_inv = np.eye(2) + (1.0 / (1.0 + g) - 1.0) * np.outer(u, u)
    return np.asarray(S_inv @ _nearest_on_polygon(poly @ S.T, S @ x))



# --------------------------------------------------------------------------- diagnosed faults


def _fault_bounds(
    robot: OmniRobot, wheel_speeds: FloatArray, levels: dict[int, float]
) -> tuple[FloatArray, FloatArray]:
    """Eq. 1's torque bounds with each failed wheel at its stuck level.

    A failed brake stuck at level ``c`` (0: it gives nothing) resists its wheel with ``c``
    whenever the wheel turns (``tau = -c sgn(phi_dot)``, fixed) and holds it with up to ``c``
    at rest.
    """
    tmax, eps = robot.max_brake_torque, robot.speed_eps
    w = wheel_speeds
    lo = np.where(w > eps, -tmax, np.where(w < -eps, 0.0, -tmax))
    hi = np.where(w > eps, 0.0, tmax)
    for i, c in levels.items():
        if w[i] > eps:
            lo[i] = hi[i] = -c
        elif w[i] < -eps:
            lo[i] = hi[i] = c
        else:
            lo[i], hi[i] = -c, c
    return lo.astype(float), hi.astype(float)


def _speed_key(robot: OmniRobot, wheel_speeds: FloatArray) -> tuple[int, ...]:
    eps = robot.speed_eps
    return tuple(0 if abs(x) <= eps else (1 if x > 0 else 2) for x in wheel_speeds.tolist())


def _faulty_polygon(robot: OmniRobot, lo: FloatArray, hi: FloatArray) -> FloatArray | None:
    """The zero-moment force polygon of the torque box ``[lo, hi]`` (None if the slice is empty)."""
    verts = _slice_vertices(robot, lo, hi)
    if len(verts) == 0:
        return None
    a, _ = _force_map(robot)
    return _convex_hull(verts @ a.T, robot.max_brake_torque * float(np.max(np.abs(a))))


def _max_brake_force(robot: OmniRobot) -> float:
    """The largest force magnitude the robot's brakes give (a corner of the torque box), N."""
    a, _ = _force_map(robot)
    k = a.shape[1]
    corners = np.array([[(1.0 if (c >> i) & 1 else -1.0) for i in range(k)] for c in range(1 << k)])
    return float(np.max(np.linalg.norm(corners @ a.T, axis=-1))) * robot.max_brake_torque


#: Candidate yaws of :func:`_best_yaw` (5° apart).
_YAW_GRID = np.arange(72) * (2.0 * math.pi / 72)
_YAW_C, _YAW_S = np.cos(_YAW_GRID), np.sin(_YAW_GRID)


class _FaultyRobot:
    """A robot with diagnosed failed brakes: its polygons by speed pattern, and the best yaw.

    Every robot can build this for any failed robot from the plan alone (layout and stuck
    levels), so the failed robot and the others agree on what it can do at a given yaw.
    """

    def __init__(self, robot: OmniRobot, levels: dict[int, float]) -> None:
        self.robot = robot
        self.levels = dict(levels)
        self._polys: dict[tuple[int, ...], FloatArray | None] = {}
        self._jv = np.asarray(robot.wheel_jacobian[:, :2])

    def polygon(self, wheel_speeds: FloatArray) -> FloatArray | None:
        key = _speed_key(self.robot, wheel_speeds)
        if key not in self._polys:
            lo, hi = _fault_bounds(self.robot, wheel_speeds, self.levels)
            self._polys[key] = _faulty_polygon(self.robot, lo, hi)
        return self._polys[key]

    def yaw_costs(
        self, v_world: FloatArray, f_world: FloatArray, arm_world: FloatArray, priority: float
    ) -> tuple[FloatArray, FloatArray]:
        """For every candidate yaw of the grid (turning stopped, ``omega = 0``): the relative
        error of the best force (metric of :func:`moment_weighted_projection`) and that force
        in the world frame, shapes (72,) and (72, 2)."""
        c, s = _YAW_C, _YAW_S
        vb = np.stack([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]], axis=1)
        speeds = vb @ self._jv.T
        pn = math.hypot(float(arm_world[0]), float(arm_world[1]))
        u = arm_world / pn if pn > 0.0 else np.zeros(2)
        rho = 0.0 if math.isinf(priority) else priority

        def norm2(d: FloatArray) -> float:
            return float(d @ d) + rho * float(d @ u) ** 2

        scale = norm2(f_world) + 1e-12
        costs = np.full(len(c), math.inf)
        best = np.zeros((len(c), 2))
        for k in range(len(c)):
            poly = self.polygon(speeds[k])
            if poly is None:
                continue
            fb = np.array([c[k] * f_world[0] + s[k] * f_world[1], -s[k] * f_world[0] + c[k] * f_world[1]])
            ab = np.array([c[k] * arm_world[0] + s[k] * arm_world[1], -s[k] * arm_world[0] + c[k] * arm_world[1]])
            q = _moment_weighted_projection(poly, fb, ab, priority)
            qw = np.array([c[k] * q[0] - s[k] * q[1], s[k] * q[0] + c[k] * q[1]])
            best[k] = qw
            costs[k] = norm2(qw - f_world) / scale
        return costs, best


class CapacityController(RobotController):
    """Ours: eq. 30 with :func:`signed_compensation`, realised on the robot's own exact polygon by
    :func:`moment_weighted_projection` with :attr:`moment_priority` (module docstring)."""

    name = "capacity"
    _fast_capable = True
    #: Weight of the moment in the realisation (0: eq. 10's nearest point, inf: exact moment).
    #: 10 measured best overall on the paper path (inf: smaller heading error, larger lateral
    #: error and more human work; see the report).
    moment_priority: ClassVar[float] = 10.0

    #: What a diagnosed brake failure changes (module docstring, item 3). ``"gated"``
    #: (shipped): ``"share"`` where it was measured not to hurt (two robots, a brake stuck at
    #: 0), nothing elsewhere (:meth:`acted_faults`). ``"integral"`` (measured, selectable): the
    #: healthy robots make a heading integral (:meth:`heading_integral_gains`);
    #: ``"gated-integral"`` both. Measured and not shipped: ``"share"`` the others share
    #: the failed robot's moment; ``"none"`` nothing; ``"realise"`` the failed robot realises
    #: its force on the polygon its live brakes give; ``"steer"`` it also turns its yaw (a
    #: deliberate brake moment) to where that polygon best gives its force; ``"steer-share"``
    #: steer and share; ``"steer-residual"`` steer, and the others share only the moment the
    #: failed robot cannot make at its best yaw.
    fault_rule: ClassVar[str] = "gated"
    #: The heading integral of the ``"integral"`` rules (module docstring, item 3): integral
    #: time ``T_i`` in units of the PD's ``kd / kp``; the clamp in units of its bound
    #: (``integral_bound``: ``"force"`` the failed robots' ``sum |F_v_j| |p_j|``, ``"capacity"``
    #: their brakes' largest force times ``|p_j|``); the leak time in units of ``T_i`` (0: none)
    #: while the robot does not integrate; the object speed below which it does not (m/s);
    #: ``integral_gate`` ``"realised"`` (conditional integration on this robot's own last
    #: moment shortfall, beyond ``integral_gap_tol`` relative) or ``"eq18"`` (integrate while
    #: some healthy robot passes eq. 18, share among those only; measured worse, module
    #: docstring).
    integral_time_factor: ClassVar[float] = 4.0
    integral_clamp: ClassVar[float] = 1.0
    integral_leak_factor: ClassVar[float] = 1.0
    integral_min_speed: ClassVar[float] = 0.05
    integral_bound: ClassVar[str] = "force"
    integral_gate: ClassVar[str] = "realised"
    integral_gap_tol: ClassVar[float] = 0.05
    #: Yaw steering: desired turn rate per rad of yaw error (1/s), its bound (rad/s), the
    #: dead band (rad), the wheel torque per rad/s of turn-rate error (N m s) and its bound
    #: (N m, on one live wheel turning faster than ``turn_min_wheel_speed`` rad/s), the speed below
    #: which the robot does not steer (m/s) and the cost of turning away (per rad²).
    yaw_gain: ClassVar[float] = 3.0
    yaw_rate_max: ClassVar[float] = 1.5
    yaw_deadband: ClassVar[float] = math.radians(3.0)
    spin_gain: ClassVar[float] = 1.0
    turn_torque_max: ClassVar[float] = 2.0
    turn_min_wheel_speed: ClassVar[float] = 0.2
    steer_min_speed: ClassVar[float] = 0.02
    yaw_penalty: ClassVar[float] = 0.05

    def __init__(self, plan: Plan, index: int) -> None:
        super().__init__(plan, index)
        # The polygon depends on the wheel speeds only through their sign pattern (rest,
        # forward, backward per wheel), so it is computed once per pattern met.
        self._polygons: dict[tuple[int, ...], FloatArray] = {}
        self._faulty_robots: dict[tuple[int, tuple[tuple[int, float], ...]], _FaultyRobot] = {}
        # The heading integral of the "integral" rule (N m) and the time of its last update.
        self._heading_integral = 0.0
        self._integral_t: float | None = None
        self._moment_gap = 0.0

    def reset(self) -> None:
        """Forget all history, the heading integral of a diagnosed fault included."""
        super().reset()
        self._heading_integral = 0.0
        self._integral_t = None
        self._moment_gap = 0.0

    def acted_faults(self) -> tuple[DiagnosedFault, ...]:
        """The plan's diagnosed faults that change this controller's step under :attr:`fault_rule`.

        ``"gated"`` acts only where sharing was measured not to hurt: two robots, and a brake
        that gives nothing (level 0). With three robots the healthy robots' own PD terms
        already correct the pose, so a take-over double counts; a brake stuck at a level still
        brakes, so the failed robot still makes much of its force and sharing all of its
        moment over-corrects. Every other diagnosed fault runs as undiagnosed (the compiled
        step included, so the results are those of the undiagnosed run). The other rules
        (``"integral"`` included) act on every diagnosed fault, and the
        compiled step leaves every step from its time on to the reference Python step.
        """
        if self.fault_rule == "none":
            return ()
        if self.fault_rule == "gated":
            if self.plan.n_robots != 2:
                return ()
            return tuple(f for f in self.plan.faults if f.level == 0.0)
        return self.plan.faults

    def _levels(self, robot: int, t: float) -> dict[int, float]:
        """The stuck levels of ``robot``'s diagnosed failed brakes in force at ``t``, by wheel."""
        return {f.wheel: f.level for f in self.plan.faults if f.robot == robot and t >= f.at}

    def _faulty(self, robot: int, levels: dict[int, float]) -> _FaultyRobot:
        key = (robot, tuple(sorted(levels.items())))
        fr = self._faulty_robots.get(key)
        if fr is None:
            fr = self._faulty_robots[key] = _FaultyRobot(self.plan.robots[robot], levels)
        return fr

    def _polygon(self, wheel_speeds: FloatArray) -> FloatArray:
        eps = self.robot.speed_eps
        key = tuple(0 if abs(w) <= eps else (1 if w > 0 else 2) for w in wheel_speeds.tolist())
        poly = self._polygons.get(key)
        if poly is None:
            poly = feasible_force_polygon(self.robot, wheel_speeds)
            self._polygons[key] = poly
        return poly

    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """Eq. 30 with :func:`signed_compensation` in place of eqs. 24–27, plus the share of the
        moment a failed brake no longer makes (:func:`fault_compensation`)."""
        # The plan and the estimate are valid (Plan, RobotController.step): unchecked kernels.
        forces = self.all_virtual_forces(est, ref)
        velocities = _object_frame(est.heading, est.robot_velocities)
        forces_o = _object_frame(est.heading, forces)
        r_re = self.plan.r_re
        comp = _signed_compensation(r_re, velocities, forces_o, self.plan.v_eps)
        faulty = sorted({f.robot for f in self.acted_faults() if obs.t >= f.at})
        if faulty:  # only while a declared fault is in force: the checked entry point is fine
            rule = self.fault_rule
            if rule in ("share", "gated", "steer-share"):
                comp = comp + fault_compensation(r_re, velocities, forces_o, faulty, v_eps=self.plan.v_eps)
            elif rule == "gated-integral" and self.plan.n_robots == 2:
                shared = sorted({f.robot for f in self.plan.faults if f.level == 0.0 and obs.t >= f.at})
                if shared:
                    comp = comp + fault_compensation(r_re, velocities, forces_o, shared, v_eps=self.plan.v_eps)
            elif rule == "steer-residual":
                comp = comp + self._residual_compensation(est, velocities, forces_o, comp, faulty, obs.t)
            if rule in ("integral", "gated-integral"):
                comp = comp + self._integral_compensation(est, ref, velocities, forces_o, faulty, float(obs.t))
        return np.asarray(forces[self.index] + _world_frame(est.heading, comp[self.index]))

    def heading_integral_gains(self) -> tuple[float, float]:
        """``(K_I, T_i)`` of the heading integral: ``K_I = K_theta / T_i`` (N m per rad s) with
        ``K_theta = kp sum |s_i|^2`` the rotational stiffness the PD of eq. 16 gives the object
        and ``T_i = integral_time_factor * kd / kp`` (s; ``kp``, ``kd`` half the gains' traces).
        ``K_I = 0`` (no integral) when ``kp`` or ``kd`` is 0."""
        plan = self.plan
        kp = 0.5 * float(np.trace(plan.kp))
        kd = 0.5 * float(np.trace(plan.kd))
        if kp <= 0.0 or kd <= 0.0:
            return 0.0, math.inf
        t_i = self.integral_time_factor * (kd / kp)
        return kp * float(np.sum(plan.attachments**2)) / t_i, t_i

    def _integral_compensation(
        self,
        est: ObjectEstimate,
        ref: Reference,
        velocities: FloatArray,
        forces_o: FloatArray,
        faulty: Sequence[int],
        t: float,
    ) -> FloatArray:
        """The heading integral ``M_I`` shared like ``N_un`` by the robots without a fault that
        can take it (eq. 18), after one update of ``M_I`` (anti-windup: clamp, leak)."""
        r = self.plan.r_re
        n = r.shape[0]
        p = _moment_arm(r)
        unable = np.asarray(_cannot_generate(velocities, forces_o, self.plan.v_eps), dtype=bool)
        failed = np.zeros(n, dtype=bool)
        failed[list(faulty)] = True
        arm = np.linalg.norm(p, axis=-1)
        if self.integral_gate == "realised":
            # Conditional integration on this robot's own realisation: no further in the
            # direction its brakes fell short of at the last step.
            unable = np.zeros(n, dtype=bool)
            gap = self._moment_gap
            can = not failed[self.index] and arm[self.index] > 0.0
        else:
            gap = 0.0
            can = bool(np.any(~failed & ~unable & (arm > 0.0)))
        moving = math.hypot(float(est.velocity[0]), float(est.velocity[1])) > self.integral_min_speed
        dt = 0.0 if self._integral_t is None else max(t - self._integral_t, 0.0)
        self._integral_t = t
        k_i, t_i = self.heading_integral_gains()
        if self.integral_bound == "force":
            bound = float(np.sum(np.linalg.norm(forces_o[failed], axis=-1) * arm[failed]))
        else:  # "capacity": the failed robots' largest brake force about the representative point
            bound = sum(_max_brake_force(self.plan.robots[j]) * float(arm[j]) for j in faulty)
        m_max = self.integral_clamp * bound
        e = (ref.heading - est.heading + math.pi) % (2.0 * math.pi) - math.pi
        m = self._heading_integral
        if can and moving and not gap * e > 0.0:
            m = m + k_i * e * dt
        elif self.integral_leak_factor > 0.0 and math.isfinite(t_i):
            kp, kd = float(np.trace(self.plan.kp)), float(np.trace(self.plan.kd))
            m *= math.exp(-dt / (self.integral_leak_factor * self.integral_time_factor * kd / kp))
        m = min(max(m, -m_max), m_max)
        self._heading_integral = m
        return _share_missing(m, p, failed, unable)

    def _residual_compensation(
        self,
        est: ObjectEstimate,
        velocities: FloatArray,
        forces_o: FloatArray,
        comp: FloatArray,
        faulty: Sequence[int],
        t: float,
    ) -> FloatArray:
        """The moment each failed robot cannot make even at its best yaw, shared like ``N_un``."""
        r = self.plan.r_re
        n = r.shape[0]
        p = _moment_arm(r)
        unable = np.asarray(_cannot_generate(velocities, forces_o, self.plan.v_eps), dtype=bool)
        failed = np.zeros(n, dtype=bool)
        missing = 0.0
        for j in faulty:
            failed[j] = True
            if unable[j]:
                continue
            fj = forces_o[j] + comp[j]
            fr = self._faulty(j, self._levels(j, t))
            costs, best = fr.yaw_costs(
                est.robot_velocities[j],
                _world_frame(est.heading, fj),
                _world_from_body(est.heading, p[j]),
                self.moment_priority,
            )
            k = int(np.argmin(costs))
            q = _object_frame(est.heading, best[k]) if math.isfinite(float(costs[k])) else np.zeros(2)
            missing += float((fj - q) @ p[j])
        return _share_missing(missing, p, failed, unable)

    def brake_target(self, force_robot: FloatArray, obs: RobotObservation, est: ObjectEstimate) -> FloatArray:
        """Keep the planned moment on the exact polygon of this robot's current motion."""
        arm_world = _world_from_body(est.heading, _moment_arm(self.plan.r_re[self.index]))
        arm_robot = _body_from_world(est.own_yaw, arm_world)
        poly = self._polygon(np.asarray(obs.wheel_speeds, dtype=float))
        return _moment_weighted_projection(poly, force_robot, arm_robot, self.moment_priority)

    def _allocate(self, force_world: FloatArray, est: ObjectEstimate, obs: RobotObservation) -> ControlOutput:
        """The reference allocation, unless this robot has a diagnosed failed brake and the
        fault rule makes it use the brakes it has (:attr:`fault_rule`)."""
        if self.fault_rule in ("integral", "gated-integral"):
            out = super()._allocate(force_world, est, obs)
            arm_world = _world_from_body(est.heading, _moment_arm(self.plan.r_re[self.index]))
            gap = float((out.virtual_force - out.brake_force) @ arm_world)
            tol = self.integral_gap_tol * (1.0 + abs(float(out.virtual_force @ arm_world)))
            self._moment_gap = gap if abs(gap) > tol else 0.0
            return out
        if self.fault_rule not in ("realise", "steer", "steer-share", "steer-residual") or self.robot.n_wheels != 3:
            return super()._allocate(force_world, est, obs)
        levels = self._levels(self.index, float(obs.t))
        if not levels:
            return super()._allocate(force_world, est, obs)
        robot = self.robot
        fr = self._faulty(self.index, levels)
        w = np.asarray(obs.wheel_speeds, dtype=float)
        poly = fr.polygon(w)
        if poly is None:  # a stuck level no zero-moment torques balance: the reference
            return super()._allocate(force_world, est, obs)
        psi = est.own_yaw
        arm_world = _world_from_body(est.heading, _moment_arm(self.plan.r_re[self.index]))
        q = _moment_weighted_projection(
            poly, _body_from_world(psi, force_world), _body_from_world(psi, arm_world), self.moment_priority
        )
        lo, hi = _fault_bounds(robot, w, levels)
        tau = np.clip(_zero_moment_map(robot) @ q, lo, hi)
        if self.fault_rule != "realise":
            tau = self._steer(fr, tau, lo, hi, levels, force_world, arm_world, est)
        brake_world = _world_from_body(psi, tau @ robot.wheel_jacobian[:, :2])
        return ControlOutput(
            commands=_readonly(np.abs(tau)),
            virtual_force=_readonly(force_world),
            brake_force=_readonly(brake_world),
            assist=_readonly(force_world - brake_world),
            feasible=bool(np.all(np.abs(force_world - brake_world) <= 1e-9 * (1.0 + np.abs(force_world)))),
        )

    def _steer(
        self,
        fr: _FaultyRobot,
        tau: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        levels: dict[int, float],
        force_world: FloatArray,
        arm_world: FloatArray,
        est: ObjectEstimate,
    ) -> FloatArray:
        """Add to the zero-moment torques the brake moment that turns the robot toward the yaw
        where its live brakes best give ``force_world``."""
        nu = est.own_body_velocity
        psi = est.own_yaw
        v_world = _world_from_body(psi, np.asarray(nu[:2], dtype=float))
        w = np.asarray(self.robot.wheel_speeds(nu), dtype=float)
        slip = self.turn_min_wheel_speed
        # A wheel at rest is held, not turned: only wheels turning now can brake a turn.
        up = [i for i in range(len(w)) if i not in levels and w[i] < -slip]
        down = [i for i in range(len(w)) if i not in levels and w[i] > slip]
        can_up, can_down = bool(up), bool(down)
        omega_des = 0.0
        if math.hypot(float(v_world[0]), float(v_world[1])) > self.steer_min_speed and np.any(force_world != 0.0):
            costs, _ = fr.yaw_costs(v_world, force_world, arm_world, self.moment_priority)
            d = (_YAW_GRID - psi + math.pi) % (2.0 * math.pi) - math.pi
            # A brake turns the robot only the way its wheel turns it (it dissipates): a turn
            # that no live, turning wheel can brake for now goes the other way round.
            if not can_up:
                d = np.where(d > 0.0, d - 2.0 * math.pi, d)
            if not can_down:
                d = np.where(d < 0.0, d + 2.0 * math.pi, d)
            total = costs + self.yaw_penalty * d * d
            k = int(np.argmin(total))
            if math.isfinite(float(total[k])):
                e = -float(d[k])  # psi - psi*
                if abs(e) > self.yaw_deadband:
                    omega_des = min(max(-self.yaw_gain * e, -self.yaw_rate_max), self.yaw_rate_max)
        dn = min(max(self.spin_gain * (omega_des - float(nu[2])), -self.turn_torque_max), self.turn_torque_max)
        if dn == 0.0:
            return tau
        # One live wheel takes the extra torque: the one whose force side effect (this robot
        # frame) leaves the force nearest to the target, in the metric of the realisation.
        a = self.robot.wheel_jacobian[:, :2]
        f_body = _body_from_world(psi, force_world)
        arm_b = _body_from_world(psi, arm_world)
        pn = math.hypot(float(arm_b[0]), float(arm_b[1]))
        u = arm_b / pn if pn > 0.0 else np.zeros(2)
        best, best_cost = tau, math.inf
        for i in up if dn > 0.0 else down:
            trial = tau.copy()
            trial[i] = min(max(trial[i] + dn, lo[i]), hi[i])
            if abs(trial[i]) <= abs(tau[i]):  # turn by braking harder, not by releasing
                continue
            d = trial @ a - f_body
            cost = float(d @ d) + self.moment_priority * float(d @ u) ** 2
            if cost < best_cost:
                best, best_cost = trial, cost
        return best
