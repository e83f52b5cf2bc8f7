"""The closed loop of :func:`passivebot.sim.simulate` in one compiled pass (see :mod:`passivebot.sim_fast`).

:func:`closed_loop` runs plant steps ``i0 .. i1`` of a run exactly as ``simulate`` drives a
:class:`~passivebot.sim.Simulation`: at every control step each robot's own observation
(its wheel speeds, odometry and free-joint reading: ideal, quantised or noisy sensors) goes to its
own compiled control step (:func:`passivebot._fast.control_kernels.control_step`, one per
robot, with its own state: nothing is shared between robots but the plant); then the
pusher's force (:class:`passivebot.human.Pusher` along the heading, no noise), a record when
one is due (:meth:`Simulation._record <passivebot.sim.Simulation._record>`'s columns), and one
plant step (brake lag and failures of :func:`passivebot.plant.stepper.brake_levels`, the
velocity step of :func:`passivebot._fast.brake_kernels.velocity_step_kernel`, or from
:data:`ARROW_MIN_ROBOTS` robots on the O(n) :func:`passivebot._fast.arrow_kernels.arrow_velocity_step`,
wheel angles, odometry as :func:`passivebot._fast.plant_kernels.odometry_step`, energies).

Why by hand: the Python loop spends about 170 µs a step calling these pieces (each already
compiled or vectorised) through Python objects; here they are one machine-code loop with no
allocation at all (its buffers come from :func:`workspace` and :func:`loop_buffers`). The
arithmetic is that of the reference in the same order, so the two agree to rounding (the
tests compare them).

Why without reference counting: the loop and everything it calls are compiled with
:func:`~passivebot._fast.jit_bare` (numba's ``_nrt=False``). With reference counting on, numba
increments and decrements the count of every array a compiled function passes to another
(and of every row view such as ``odo[r]``): about 40 atomic updates for one velocity step's
call alone, which cost a third of the paper run (measured on the same machine, interleaved:
61-63 ms before, 44.5 ms after, the same bytes recorded). The caller keeps every buffer alive.

Layouts: the loop's scalar state ``S`` is :data:`S_*`; the records are written at row
``S[S_NREC]`` of each ``r_*`` array, the control-step feasibility at ``S[S_NCTRL]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from passivebot._fast import arrow_kernels as ak
from passivebot._fast import brake_kernels as bk
from passivebot._fast import control_kernels as ck
from passivebot._fast import jit_bare, jit_inline, specialise, view2d
from passivebot._fast.plant_kernels import kinetic_energy

__all__ = ["DONE", "FALLBACK", "PLANT_STEP", "RUNNING", "S_SIZE", "closed_loop", "closed_loop_2x3", "integrate",
           "loop_buffers", "loop_for", "workspace"]

#: Return codes of :func:`closed_loop`.
RUNNING, DONE, FALLBACK, PLANT_STEP = 0, 1, 2, 3

# scalar state: the simulation's hint and last errors, completion, counters
S_HINT, S_NOW, S_DIST, S_LAT, S_COMPLETED, S_FINISH, S_NREC, S_NCTRL = 0, 1, 2, 3, 4, 5, 6, 7
S_SIZE = 8

# The control step compiled for the loop's own (writable, 2-D row) array types; the typed
# entry of control_kernels accepts read-only 1-D arrays only.
_control_step = jit_bare(ck.control_step.py_func)  # type: ignore[attr-defined]

#: From this many robots on, the loop's velocity step is the O(n) arrow form
#: (:mod:`passivebot._fast.arrow_kernels`). Below, the dense kernel: the Python loop's plant
#: step is that same kernel (:func:`passivebot.plant.stepper.velocity_step`, compiled), so the
#: compiled loop follows the Python loop even where a run hangs on rounding (a held wheel's
#: ~1e-18 speed on an encoder count's edge); the arrow kernel agrees with it to 1e-12 on every
#: step but not bit for bit (nor is the dense kernel bit-equal to LAPACK and daqp: it agrees
#: with them to rounding). Measured in
#: the loop (after the dense step's bit-exact speed-ups), a closed-loop step at n = 4 costs
#: 3.3 us dense and 2.5 us arrow; at n = 8, 7.1 us dense and 4.2 us arrow.
ARROW_MIN_ROBOTS = 6

#: The robot and wheel counts :func:`closed_loop` is compiled for (0: read from the arrays). The
#: module's own value is 0; :data:`closed_loop_2x3` is the same source compiled with 2 and 3
#: (:func:`passivebot._fast.specialise`): numba freezes a global into the machine code, so every
#: loop over robots, wheels and coordinates of the loop and of the kernels inlined into it
#: has a constant trip count, which LLVM unrolls, and the arrays' offsets and strides fold
#: into constants. The operations and their order are those of the general loop (the same
#: bits). Measured on the paper run (two robots of three wheels): 0.777 of the general loop's
#: time (median of 200 interleaved calls, quartiles 0.757 and 0.794).
FIXED_N, FIXED_K = 0, 0


def workspace(n: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The velocity step's float and integer scratch and its warm start (none yet), ``n`` robots, ``k`` wheels.

    From :data:`ARROW_MIN_ROBOTS` on, large enough for either kernel: a step the arrow kernel
    leaves is taken by the dense one in the same scratch (:func:`closed_loop`).
    """
    nf, ni = bk.work_sizes(n, k)
    if n >= ARROW_MIN_ROBOTS:
        af, ai = ak.arrow_work_sizes(n, k)
        nf, ni = max(nf, af), max(ni, ai)
    return np.zeros(nf), np.zeros(ni, dtype=np.int64), np.full(n * k, bk.NO_GUESS, dtype=np.int64)


def loop_buffers(n: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The float, integer and boolean buffers :func:`closed_loop` works in, ``n`` robots, ``k`` wheels.

    Floats, in order: the human's force (1, 2), the flat brake levels, the step's impulses and
    wheel speeds (``n k`` each), ``v+`` and ``v_f`` (``n + 3`` each), the six step energies,
    then the robots' readings at a control step: wheel speeds (n, k) and joint angles (n,).
    Integers: the previous step's partition (``n k``); booleans: the stuck wheels (``n k``),
    then which robots' readings came through at a control step (``n``: encoder dropout).
    """
    m, N = n * k, n + 3
    return np.zeros(8 + 4 * m + 2 * N + n), np.zeros(m, dtype=np.int64), np.zeros(m + n, dtype=np.bool_)


@jit_bare
def _quantise(angle: float, counts: int) -> float:
    """:func:`passivebot.plant.sensors.quantise` of one angle."""
    if counts == 0:
        return angle
    res = 2.0 * math.pi / counts
    return math.floor(angle / res) * res


@jit_bare
def _wrap_angle(x: float) -> float:
    """:func:`passivebot.sim.wrap_angle`: ``math.remainder(x, 2 pi)`` by CPython's own algorithm
    (exact: ``np.fmod`` is C fmod, exact and the correction is a Sterbenz subtraction), ``-pi`` as ``pi``."""
    y = 2.0 * math.pi
    absx = abs(x)
    m = np.fmod(absx, y)
    c = y - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:
        r = m - 2.0 * np.fmod(0.5 * (absx - m), y)
    a = math.copysign(1.0, x) * r
    return math.pi if a == -math.pi else a


@jit_bare
def _path_errors(P: Any, grid: Any, px: float, py: float, hint: float, window: float) -> tuple[float, float, float]:
    """:func:`passivebot.sim.path_errors`: ``(s, distance, lateral)``; ``hint`` NaN: no hint."""
    if math.isnan(hint):
        s = ck._nearest_global(P, px, py)
    else:
        s = ck._nearest_near(P, grid, px, py, hint, window)
    x, y, tx, ty, _h, _k = ck._path_at(P, s)
    dx, dy = px - x, py - y
    return s, math.hypot(dx, dy), tx * dy - ty * dx


#: Layout of the pusher's constants ``Hc`` and of its random state ``hs`` (:func:`_pusher`).
H_SPEED, H_GAIN, H_MAX, H_OFFSET, H_FEEDFORWARD, H_HANDLE = 0, 1, 2, 3, 4, 5
H_NOISE, H_TAU, H_FRACTION, H_INTERVAL = 7, 8, 9, 10
H_SIZE = 11
HS_X, HS_T, HS_FACTOR, HS_NEXT = 0, 2, 3, 4
HS_SIZE = 5


@jit_bare
def _speed_factor(Hc: Any, hs: Any, rng: Any, t: float) -> float:
    """:meth:`passivebot.human.PiecewiseSpeed.factor`: the state in ``hs`` (NaN: no change time yet)."""
    f = Hc[H_FRACTION]
    if f == 0.0:
        return 1.0
    if math.isnan(hs[HS_NEXT]):
        hs[HS_FACTOR] = 1.0 + f * rng.uniform(-1.0, 1.0)
        hs[HS_NEXT] = t + rng.exponential(Hc[H_INTERVAL])
    while t >= hs[HS_NEXT]:
        hs[HS_FACTOR] = 1.0 + f * rng.uniform(-1.0, 1.0)
        hs[HS_NEXT] += rng.exponential(Hc[H_INTERVAL])
    return hs[HS_FACTOR]


@jit_bare
def _force_noise(Hc: Any, hs: Any, rng: Any, t: float) -> tuple[float, float]:
    """:meth:`passivebot.human.OUForceNoise.sample` (std > 0): the state in ``hs`` (time NaN: none yet)."""
    sigma = Hc[H_NOISE]
    if math.isnan(hs[HS_T]):
        z0 = rng.standard_normal()
        z1 = rng.standard_normal()
        hs[HS_X], hs[HS_X + 1] = sigma * z0, sigma * z1
    elif t > hs[HS_T]:
        a = math.exp(-(t - hs[HS_T]) / Hc[H_TAU])
        g = sigma * math.sqrt(max(0.0, 1.0 - a * a))
        x0, x1 = a * hs[HS_X], a * hs[HS_X + 1]
        z0 = rng.standard_normal()
        z1 = rng.standard_normal()
        hs[HS_X], hs[HS_X + 1] = x0 + g * z0, x1 + g * z1
    hs[HS_T] = t
    return hs[HS_X], hs[HS_X + 1]


@jit_bare
def _sensor_noise(rng: Any, noise: Any, w_read: Any, j_read: Any) -> None:
    """:meth:`Plant.observe <passivebot.plant.Plant.observe>`'s noise on the readings, in its order:
    every wheel speed (robot by robot), then every joint angle (standard deviations ``noise[0]``,
    ``noise[1]``; 0: no draw)."""
    n, k = w_read.shape
    if noise[0] > 0.0:
        for r in range(n):
            for w in range(k):
                w_read[r, w] = w_read[r, w] + rng.normal(0.0, noise[0])
    if noise[1] > 0.0:
        for r in range(n):
            j_read[r] = j_read[r] + rng.normal(0.0, noise[1])


@jit_inline
def _pusher(Hc: Any, hs: Any, noise_rng: Any, speed_rng: Any, t: float, theta: float, c: float, s: float,
            vx: float, vy: float, omega: float) -> tuple[float, float]:
    """:meth:`passivebot.human.Pusher.force` along the heading, the same operations in the same order.

    ``c``, ``s`` are ``cos theta``, ``sin theta`` (the loop's, shared with the step matrices).
    With no heading offset (``o`` = +-0.0) the direction ``(cos(theta + o), sin(theta + o))``
    is ``(c, s + o)`` bit for bit: ``theta + o`` is ``theta`` but for ``theta = -0.0`` and
    ``o = +0.0`` (then +0.0), ``cos`` is even, and ``sin`` is -0.0 only at -0.0, where
    ``s + o`` gives the sign ``sin(theta + o)`` has.

    ``Hc`` (:data:`H_SIZE`): speed, gain, max force, heading offset, feedforward, handle
    (x, y), force-noise std and time constant, speed-variation fraction and mean interval.
    ``hs`` (:data:`HS_SIZE`): the force noise's last value (2) and time, the speed factor
    and its next change time, advanced in place; ``noise_rng`` and ``speed_rng`` are the
    pusher's own two child generators (a process whose parameter is 0 draws nothing), or None
    in a run with no random process at all (numba then compiles a version without any draw:
    the noiseless loop keeps the code it had).
    """
    if Hc[H_OFFSET] == 0.0:
        ex, ey = c, s + Hc[H_OFFSET]
    else:
        a = theta + Hc[H_OFFSET]
        ex, ey = math.cos(a), math.sin(a)
    push_limit = math.sqrt(max(0.0, Hc[H_MAX] ** 2 - 0.0**2))
    hx, hy = Hc[H_HANDLE], Hc[H_HANDLE + 1]
    rx, ry = c * hx - s * hy, s * hx + c * hy
    v_along = (vx - omega * ry) * ex + (vy + omega * rx) * ey
    factor = 1.0
    if speed_rng is not None and Hc[H_FRACTION] != 0.0:  # None: numba prunes the branch at compile time
        factor = _speed_factor(Hc, hs, speed_rng, t)
    push = Hc[H_GAIN] * (Hc[H_SPEED] * factor - v_along) + Hc[H_FEEDFORWARD]
    m = min(max(push, 0.0), push_limit)
    fx, fy = m * ex, m * ey
    if noise_rng is None or Hc[H_NOISE] == 0.0:
        return fx + 0.0, fy + 0.0
    nx, ny = _force_noise(Hc, hs, noise_rng, t)
    fx, fy = fx + nx, fy + ny
    back = fx * ex + fy * ey
    if back < 0.0:  # never pull
        fx, fy = fx - back * ex, fy - back * ey
    fx, fy = fx + 0.0, fy + 0.0
    mag = np.hypot(fx, fy)
    if mag > Hc[H_MAX]:
        k = Hc[H_MAX] / mag
        return fx * k, fy * k
    return fx, fy


@jit_bare
def closed_loop(
    i0: int, i1: int, n_steps: int, control_every: int, record_every: int, dt: float, finish_s: float,
    attachments: Any, body_inertia: Any, wheel_jacobians: Any, object_mass: float, object_inertia: float,
    handles: Any, rolling: Any, joint_damping: Any, joint: Any, damped: bool,
    tau_max: Any, time_constant: float, fail_robot: Any, fail_wheel: Any, fail_zero: Any, fail_value: Any,
    fail_start: Any, body_from_wheels: Any, encoder_counts: int, joint_counts: int, rng: Any, noise: Any,
    dropout: float,
    q: Any, v: Any, levels: Any, torques: Any, angles: Any, ws: Any, odo: Any, energy: Any,
    C: Any, P: Any, grid: Any, tables: Any, scratch: Any, last: Any, hints: Any, res: Any, feasible: Any,
    commands: Any, Hc: Any, hs: Any, noise_rng: Any, speed_rng: Any, heading_offset: float, window: float, S: Any,
    work: Any, iwork: Any, guess: Any,
    pending: Any, lw: Any, liw: Any, lbw: Any,
    r_t: Any, r_obj: Any, r_robot: Any, r_ws: Any, r_cmd: Any, r_tau: Any, r_force: Any, r_ke: Any,
    r_work: Any, r_diss: Any, r_des: Any, r_prog: Any, r_pos: Any, r_lat: Any, r_virt: Any, r_brake: Any,
    r_feas: Any, r_orient: Any, r_cfeas: Any,
) -> tuple[int, int]:
    """Plant steps ``i0 .. i1 - 1`` (or to the run's end); returns ``(code, next step index)``.

    ``code``: :data:`RUNNING` (``i1`` reached), :data:`DONE` (the run ended: completed or
    ``n_steps``; the last record is written), :data:`PLANT_STEP` (below), :data:`FALLBACK` (a
    controller left a step to the reference code or a command left ``[0, tau_max]``: the caller
    reruns the whole run in Python; the arrays then hold a partial run).

    ``Hc``, ``hs``, ``noise_rng`` and ``speed_rng`` are the pusher's (:func:`_pusher`).
    ``rng`` is the plant's generator (None, with the pusher's two, in a run with no random
    process: numba then compiles the loop without any draw) and ``noise`` the standard
    deviations of the wheel-speed, joint-angle and odometry-increment noise (0: none, no
    draw); numba's ``Generator.normal`` is numpy's algorithm on the same bit generator, so
    the loop draws the Python loop's numbers in its order and leaves the generator where the
    Python loop would. ``dropout`` is the
    encoder dropout's probability (:meth:`Plant.observe <passivebot.plant.Plant.observe>`: a
    uniform draw per robot after the readings' noise; a robot whose reading is lost does what
    :meth:`RobotController.step <passivebot.control.RobotController.step>` does on an invalid
    observation: it forgets its joint reading and path hint and releases its brakes, not
    feasible); it needs ``rng``.

    The plant state ``q, v, levels, torques, angles, ws, odo`` (``(n, k)`` and ``(n, 3)``
    arrays) and ``energy`` (human work, brake, rolling, joint dissipation, J) are advanced in
    place; so are the controllers' ``last`` (n, 3: last time, last joint reading, has one),
    ``hints`` (arc-length hints, NaN: none), ``scratch``, ``res``, ``feasible`` and the held
    ``commands``, and ``S``. ``work`` and ``iwork`` are the velocity step's scratch and
    ``guess`` its warm start, kept from step to step (:func:`workspace`); ``lw``, ``liw`` and
    ``lbw`` are the loop's own buffers (:func:`loop_buffers`).

    :data:`PLANT_STEP`: the compiled velocity step left step ``i`` to the reference
    (:func:`passivebot._fast.brake_kernels.velocity_step_kernel`'s fallback; from
    :data:`ARROW_MIN_ROBOTS` on, a step the arrow kernel leaves is first taken by that dense
    kernel, warm from the previous step's partition, and only one it leaves too comes here); the brake levels
    of the step are in ``levels`` and the human's force in ``pending``; the caller takes the
    velocity step, applies it with :func:`integrate` and resumes at ``i + 1`` (with a cold
    ``guess``).
    """
    n, k = levels.shape
    if FIXED_N != 0:  # a copy compiled for fixed counts (closed_loop_2x3): constants, not the shape
        n, k = FIXED_N, FIXED_K
    N = n + 3
    nf = fail_robot.shape[0]
    m = n * k
    forces = view2d(lw, 0, 1, 2)
    flat_levels = lw[2 : 2 + m]
    out_imp = lw[2 + m : 2 + 2 * m]
    out_ws = lw[2 + 2 * m : 2 + 3 * m]
    out_v = lw[2 + 3 * m : 2 + 3 * m + N]
    out_vfree = lw[2 + 3 * m + N : 2 + 3 * m + 2 * N]
    out_en = lw[2 + 3 * m + 2 * N : 8 + 3 * m + 2 * N]
    w_read = view2d(lw, 8 + 3 * m + 2 * N, n, k)
    j_read = lw[8 + 4 * m + 2 * N : 8 + 4 * m + 2 * N + n]
    prev_guess = liw[:m]
    out_stick = lbw[:m]
    valid = lbw[m : m + n]
    for r in range(n):
        valid[r] = True
    i = i0
    # i % control_every and i % record_every, kept as counters (an integer division costs
    # tens of cycles; a step at n = 2 is a few thousand)
    c_phase, r_phase = i0 % control_every, i0 % record_every
    while i < i1:
        t = dt * i
        control = c_phase == 0
        if control:
            # Simulation.observations: the errors of this instant, then each robot's own step.
            s, d, lat = _path_errors(P, grid, q[0], q[1], S[S_HINT], window)
            S[S_HINT], S[S_NOW], S[S_DIST], S[S_LAT] = s, s, d, lat
            # Plant.observe: every robot's wheel speeds, then every joint angle, each reading
            # with its noise drawn in that order (the order of the plant's rng in the Python loop).
            for r in range(n):
                for w in range(k):
                    w_read[r, w] = ws[r, w]
                j_read[r] = _quantise(q[3 + r] - q[2], joint_counts)
            # numba prunes this at compile time for a None rng (a run with no random process)
            if rng is not None and (noise[0] > 0.0 or noise[1] > 0.0 or dropout > 0.0):
                _sensor_noise(rng, noise, w_read, j_read)
                if dropout > 0.0:  # then which readings came through, robot by robot
                    for r in range(n):
                        valid[r] = rng.random() >= dropout
            for r in range(n):
                if not valid[r]:
                    # RobotController.step on an invalid observation: reset(), then the safe
                    # output (brakes released, no force, not feasible).
                    last[r, 2] = 0.0
                    hints[r] = math.nan
                    feasible[r] = False
                    for j in range(res.shape[1]):
                        res[r, j] = 0.0
                    for w in range(k):
                        commands[r, w] = 0.0
                    continue
                jr = j_read[r]
                code = _control_step(C[r], P, grid, tables[r], odo[r], w_read[r], jr, t, last[r, 0], last[r, 1],
                                     last[r, 2] != 0.0, hints[r], scratch[r], res[r])
                if code > 1:
                    return FALLBACK, i
                last[r, 0], last[r, 1], last[r, 2] = t, jr, 1.0
                hints[r] = scratch[r, ck.E_S]
                feasible[r] = code == 1
                for w in range(k):
                    c = res[r, w]
                    if not (c >= 0.0 and c <= tau_max[r, w]):
                        return FALLBACK, i  # Plant.check_commands decides (an error or a clip)
                    commands[r, w] = c
            nc = int(S[S_NCTRL])
            for r in range(n):
                r_cfeas[nc, r] = feasible[r]
            S[S_NCTRL] = nc + 1
            if S[S_NOW] >= finish_s:
                S[S_COMPLETED], S[S_FINISH] = 1.0, t
        completed = S[S_COMPLETED] != 0.0
        ct, st = math.cos(q[2]), math.sin(q[2])  # for the pusher and the step matrices
        fx, fy = _pusher(Hc, hs, noise_rng, speed_rng, t, q[2], ct, st, v[0], v[1], v[2])
        if r_phase == 0 or completed or i == n_steps:
            if not control:
                s, d, lat = _path_errors(P, grid, q[0], q[1], S[S_HINT], window)
                S[S_NOW], S[S_DIST], S[S_LAT] = s, d, lat
            _record(int(S[S_NREC]), t, q, v, ws, commands, torques, fx, fy, energy, S, P, heading_offset,
                    attachments, body_inertia, object_mass, object_inertia, res, feasible, r_t, r_obj, r_robot,
                    r_ws, r_cmd, r_tau, r_force, r_ke, r_work, r_diss, r_des, r_prog, r_pos, r_lat, r_virt, r_brake,
                    r_feas, r_orient)
            S[S_NREC] += 1.0
        if completed or i == n_steps:
            return DONE, i
        # Plant.step: brake_levels, then the velocity step and the integration.
        lag = 0.0 if time_constant == 0.0 else -math.expm1(-dt / time_constant)
        for r in range(n):
            for w in range(k):
                if time_constant == 0.0:
                    levels[r, w] = commands[r, w]
                else:
                    levels[r, w] = levels[r, w] + lag * (commands[r, w] - levels[r, w])
        for f in range(nf):
            if t >= fail_start[f]:
                levels[fail_robot[f], fail_wheel[f]] = 0.0 if fail_zero[f] else fail_value[f]
        for r in range(n):
            for w in range(k):
                flat_levels[r * k + w] = levels[r, w]
        forces[0, 0], forces[0, 1] = fx, fy
        status = 1
        if n >= ARROW_MIN_ROBOTS:
            for r in range(n * k):
                prev_guess[r] = guess[r]
            status, _ = ak.arrow_velocity_step(q, v, flat_levels, forces, dt, attachments, body_inertia,
                                               wheel_jacobians, object_mass, object_inertia, handles, rolling,
                                               joint_damping, joint, damped, out_v, out_vfree, out_imp, out_ws,
                                               out_stick, out_en, work, iwork, guess)
            if status != 0:
                # The arrow's QP left this step (measured: its path cycling on a degenerate
                # partition, a stuck wheel's multiplier within rounding of 0; up to 29 % of the
                # steps at n = 12 on the loop path). The dense kernel takes it below, without
                # leaving the loop, warm from the previous step's partition (kept only by its
                # KKT test, as every guess).
                for r in range(n * k):
                    guess[r] = prev_guess[r]
        if status != 0:
            status, _ = bk.velocity_step_counted(q, v, flat_levels, forces, dt, attachments, body_inertia,
                                                 wheel_jacobians, object_mass, object_inertia, handles, rolling,
                                                 joint_damping, joint, damped, out_v, out_vfree, out_imp, out_ws,
                                                 out_stick, out_en, work, iwork, guess, ct, st, False, n, k)
        if status != 0:
            pending[0], pending[1] = fx, fy
            return PLANT_STEP, i  # the caller takes this plant step by the reference and resumes at i + 1
        integrate(dt, out_v, out_imp, out_ws, out_en, q, v, torques, angles, ws, odo, energy, body_from_wheels,
                  encoder_counts, rng, noise[2], n, k)
        i += 1
        c_phase = 0 if c_phase + 1 == control_every else c_phase + 1
        r_phase = 0 if r_phase + 1 == record_every else r_phase + 1
    return RUNNING, i


@jit_inline
def integrate(
    dt: float, vp: Any, impulses: Any, speeds: Any, energies: Any, q: Any, v: Any, torques: Any, angles: Any,
    ws: Any, odo: Any, energy: Any, body_from_wheels: Any, encoder_counts: int, rng: Any, odometry_noise: float,
    n: int = 0, k: int = 0,
) -> None:
    """The rest of :meth:`Plant.step <passivebot.plant.Plant.step>` after its velocity step, in place.

    ``q += dt v+``, ``v = v+``, torques ``lambda / dt``, wheel angles and speeds, odometry
    (:meth:`OdometryModel.update <passivebot.plant.sensors.OdometryModel.update>`:
    :func:`~passivebot._fast.plant_kernels.odometry_step`'s arithmetic from the encoder
    increments, plus their noise from ``rng`` when ``odometry_noise > 0``, drawn wheel by
    wheel in the order of the Python loop's ``(n, k)`` array) and the cumulative energies from
    the step's ``energies`` (the six of :class:`~passivebot.plant.stepper.StepOutput`). ``n``,
    ``k``: the robot and wheel counts, 0 (the default) to read them from ``ws``.
    """
    if n == 0:
        n, k = ws.shape
    for r in range(n):
        d0 = d1 = d2 = 0.0
        for w in range(k):
            after = angles[r, w] + dt * speeds[r * k + w]
            if encoder_counts == 0:
                dphi = after - angles[r, w]
            else:
                dphi = _quantise(after, encoder_counts) - _quantise(angles[r, w], encoder_counts)
            if rng is not None:  # pruned at compile time for None
                if odometry_noise > 0.0:
                    dphi = dphi + rng.normal(0.0, odometry_noise)
            d0 += body_from_wheels[r, 0, w] * dphi
            d1 += body_from_wheels[r, 1, w] * dphi
            d2 += body_from_wheels[r, 2, w] * dphi
            angles[r, w] = after
            ws[r, w] = speeds[r * k + w]
            torques[r, w] = impulses[r * k + w] / dt
        mid = odo[r, 2] + 0.5 * d2
        c, sn = math.cos(mid), math.sin(mid)
        odo[r, 0] += c * d0 - sn * d1
        odo[r, 1] += sn * d0 + c * d1
        odo[r, 2] += d2
    for j in range(n + 3):
        q[j] = q[j] + dt * vp[j]
        v[j] = vp[j]
    energy[0] = energy[0] + energies[2]
    energy[1] = energy[1] + energies[3]
    energy[2] = energy[2] + energies[4]
    energy[3] = energy[3] + energies[5]


@jit_bare
def _record(
    row: int, t: float, q: Any, v: Any, ws: Any, commands: Any, torques: Any, fx: float, fy: float, energy: Any,
    S: Any, P: Any, heading_offset: float, attachments: Any, body_inertia: Any, object_mass: float,
    object_inertia: float, res: Any, feasible: Any, r_t: Any, r_obj: Any, r_robot: Any, r_ws: Any, r_cmd: Any,
    r_tau: Any, r_force: Any, r_ke: Any, r_work: Any, r_diss: Any, r_des: Any, r_prog: Any, r_pos: Any,
    r_lat: Any, r_virt: Any, r_brake: Any, r_feas: Any, r_orient: Any,
) -> None:
    """One sample of every :data:`passivebot.sim._RECORDED` column (``Simulation._record``)."""
    n, k = ws.shape
    r_t[row] = t
    for j in range(3):
        r_obj[row, j] = q[j]
    c, s = math.cos(q[2]), math.sin(q[2])
    for r in range(n):  # PlantModel.robot_poses
        r_robot[row, r, 0] = q[0] + c * attachments[r, 0] - s * attachments[r, 1]
        r_robot[row, r, 1] = q[1] + s * attachments[r, 0] + c * attachments[r, 1]
        r_robot[row, r, 2] = q[3 + r]
        for w in range(k):
            r_ws[row, r, w] = ws[r, w]
            r_cmd[row, r, w] = commands[r, w]
            r_tau[row, r, w] = torques[r, w]
        r_virt[row, r, 0], r_virt[row, r, 1] = res[r, 3], res[r, 4]
        r_brake[row, r, 0], r_brake[row, r, 1] = res[r, 5], res[r, 6]
        r_feas[row, r] = feasible[r]
    r_force[row, 0], r_force[row, 1] = fx, fy
    r_ke[row] = kinetic_energy(q, v, attachments, body_inertia, object_mass, object_inertia)
    r_work[row] = energy[0]
    r_diss[row] = energy[1] + energy[2] + energy[3]
    x, y, _tx, _ty, h, _kappa = ck._path_at(P, S[S_NOW])
    r_des[row, 0], r_des[row, 1], r_des[row, 2] = x, y, h + heading_offset
    r_prog[row] = S[S_NOW]
    r_pos[row] = S[S_DIST]
    r_lat[row] = S[S_LAT]
    r_orient[row] = _wrap_angle(q[2] - (h + heading_offset))


#: :func:`closed_loop` compiled for two robots of three wheels (the paper's), see :data:`FIXED_N`.
closed_loop_2x3 = specialise(closed_loop, "closed_loop_2x3", FIXED_N=2, FIXED_K=3)


def loop_for(n: int, k: int) -> Any:
    """The compiled loop for ``n`` robots of ``k`` wheels: :data:`closed_loop_2x3` or :func:`closed_loop`."""
    return closed_loop_2x3 if (n, k) == (2, 3) else closed_loop
