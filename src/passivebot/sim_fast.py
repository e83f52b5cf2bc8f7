"""The compiled closed loop of :func:`passivebot.sim.simulate` (numba, the ``fast`` extra).

:func:`run_compiled` runs a whole :class:`~passivebot.sim.Simulation` in
:func:`passivebot._fast.loop_kernels.closed_loop` (for two robots of three wheels its copy
compiled for those counts, ``closed_loop_2x3``) and leaves the simulation done, with its
recorder filled, so that :meth:`Simulation.finish <passivebot.sim.Simulation.finish>` builds
the same :class:`~passivebot.result.Result` as the Python loop. The robots still run apart:
each has its own compiled control step with its own constants and state, fed only its own
observation; the loop only saves the Python calls between them.

It covers the common case and declines (returns False, nothing changed) otherwise, so the
Python loop, which stays the reference, runs:

* numba enabled, and every controller covered by :func:`passivebot.control.fast_step.build`
  (``distributed`` or ``capacity`` on a path of lines and arcs, a constant heading offset,
  no diagnosed fault);
* a :class:`~passivebot.human.Pusher` pushing along the heading (its force noise and speed
  variation included, drawn from its own two generators as the Python loop does);
* the three-wheel robots' sensors (wheel-speed, joint-angle and odometry noise, encoder
  dropout, encoder quantisation, the odometry radius error, brake lag and failed brakes are
  all covered: the noise and the dropouts are drawn from the plant's own generator in the
  Python loop's order, the same numbers; a robot whose reading is lost resets and releases its
  brakes, as the controllers do).

A step the compiled code leaves to the reference (a controller's fallback, a command outside
``[0, tau_max]``, a brake step the compiled solver does not finish) makes the whole run start
again in Python, so a result never mixes the two (the plant's and the pusher's generators are
put back where they were, so the Python run draws the same noise). The agreement with the Python loop is to
rounding (``tests/test_sim_fast.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from passivebot.record_store import RELEASE_ROWS

if TYPE_CHECKING:
    from passivebot.control.controllers import RobotController
    from passivebot.sim import Simulation

__all__ = ["run_compiled"]

FloatArray = NDArray[np.float64]

#: Plant steps per call of the kernel when progress is reported (about 1 % of the run).
_CHUNKS = 100


def _controllers_packed(controllers: list[RobotController]) -> tuple[Any, ...] | None:
    """Stacked constants, path, tables and scratch of the robots' compiled steps; None if any is not covered."""
    from passivebot.control.fast_step import build

    steps = [build(c) for c in controllers]
    if any(s is None for s in steps):
        return None
    first = steps[0]
    assert first is not None
    if any(s.fault_at != math.inf or not np.array_equal(s.path, first.path) for s in steps if s is not None):
        return None
    consts = np.stack([s.consts for s in steps if s is not None])
    tables = np.stack([s.table for s in steps if s is not None])
    scratch = np.stack([s.scratch for s in steps if s is not None])
    return consts, first.path, first.grid, tables, scratch


def _human_packed(sim: Simulation) -> tuple[FloatArray, FloatArray, Any, Any] | None:
    """The pusher's constants, random state and two generators (``loop_kernels._pusher``); None if not covered."""
    from passivebot._fast import loop_kernels as lk
    from passivebot.human import Pusher

    h = sim.human
    if type(h) is not Pusher or h.direction != "heading":
        return None
    ou, speed = h.force_noise, h.speed_process
    if ou.rng is None or speed.rng is None:
        return None  # not reset: the Python loop raises what it raises
    hx, hy = (float(x) for x in h.handle)
    Hc = np.zeros(lk.H_SIZE)
    Hc[: lk.H_HANDLE] = h.speed, h.gain, h.max_force, h.heading_offset, h.feedforward
    Hc[lk.H_HANDLE : lk.H_HANDLE + 2] = hx, hy
    Hc[lk.H_NOISE], Hc[lk.H_TAU] = ou.params.std, ou.params.time_constant
    Hc[lk.H_FRACTION], Hc[lk.H_INTERVAL] = speed.params.fraction, speed.params.mean_interval
    (x, t), (factor, next_change) = ou.state(), speed.state()
    hs = np.zeros(lk.HS_SIZE)
    hs[lk.HS_X : lk.HS_X + 2] = x
    hs[lk.HS_T] = math.nan if t is None else t
    hs[lk.HS_FACTOR] = factor
    hs[lk.HS_NEXT] = math.nan if next_change is None else next_change
    return Hc, hs, ou.rng, speed.rng


def _human_unpacked(sim: Simulation, hs: FloatArray) -> None:
    """Leave the pusher's random processes where the compiled loop left them."""
    from passivebot._fast import loop_kernels as lk
    from passivebot.human import Pusher

    h = sim.human
    assert isinstance(h, Pusher)  # _human_packed covered it
    t, next_change = hs[lk.HS_T], hs[lk.HS_NEXT]
    h.force_noise.set_state(hs[lk.HS_X : lk.HS_X + 2], None if math.isnan(t) else float(t))
    h.speed_process.set_state(float(hs[lk.HS_FACTOR]), None if math.isnan(next_change) else float(next_change))


def run_compiled(
    sim: Simulation, controllers: list[RobotController], progress: Callable[[float], None] | None = None
) -> bool:
    """Run ``sim`` to its end in the compiled loop; False (``sim`` untouched) if it is not covered.

    Parameters
    ----------
    sim : Simulation
        Freshly built (no step taken).
    controllers : list of RobotController
        One per robot, reset; they are not stepped (the loop runs their compiled steps on
        state of its own), so after a False they start the Python loop fresh.
    progress : callable, optional
        As for :func:`passivebot.sim.simulate`.
    """
    import passivebot._fast as fast
    from passivebot.control.fast_step import _heading_offset

    if not fast.ENABLED or sim.step_index != 0 or sim.done:
        return False
    p = sim.params
    sens = p.sensors
    rng = sim.plant.rng
    noisy = sens.wheel_speed_noise > 0.0 or sens.joint_angle_noise > 0.0 or sens.odometry_increment_noise > 0.0
    random_readings = noisy or sens.encoder_dropout > 0.0
    if p.n_wheels != 3 or (random_readings and rng is None):
        return False
    human = _human_packed(sim)
    offset = _heading_offset(sim.plan.orientation)  # the controllers' own test: one law
    packed = _controllers_packed(controllers) if human is not None and offset is not None else None
    if packed is None or human is None or offset is None:
        return False
    Hc, hs, noise_rng, speed_rng = human
    from passivebot._fast import loop_kernels as lk
    from passivebot._fast.brake_kernels import NO_GUESS
    from passivebot.path import DEFAULT_WINDOW
    from passivebot.plant.stepper import velocity_step

    consts, path, grid, tables, scratch = packed
    model, state = sim.plant.model, sim.state
    n, k = p.n_robots, p.n_wheels
    fails = p.brake_failures
    fail_robot = np.array([f.robot for f in fails], dtype=np.int64)
    fail_wheel = np.array([f.wheel for f in fails], dtype=np.int64)
    fail_zero = np.array([f.mode == "stuck_zero" for f in fails], dtype=np.bool_)
    fail_value = np.array([f.value for f in fails], dtype=float)
    fail_start = np.array([f.start_time for f in fails], dtype=float)
    q, v = np.array(state.q), np.array(state.v)
    levels, torques = np.array(state.brake_levels), np.array(state.torques)
    angles, ws, odo = np.array(state.wheel_angles), np.array(state.wheel_speeds), np.array(state.odometry)
    energy = np.array([state.human_work, state.brake_dissipation, state.rolling_dissipation, state.joint_dissipation])
    last = np.zeros((n, 3))
    hints = np.full(n, math.nan)
    res = np.zeros((n, 9))
    feasible = np.zeros(n, dtype=np.bool_)
    commands = np.zeros((n, k))
    S = np.zeros(lk.S_SIZE)
    S[lk.S_HINT] = math.nan
    work, iwork, guess = lk.workspace(n, k)
    pending = np.zeros(2)
    lw, liw, lbw = lk.loop_buffers(n, k)
    noise = np.array([sens.wheel_speed_noise, sens.joint_angle_noise, sens.odometry_increment_noise])
    # A run with no random process at all passes None for all three generators, and numba
    # compiles that loop without any draw: the noiseless run keeps its machine code (the
    # generators passed in, their draws skipped at run time, cost it 2.6 to 5 %). Any random
    # process passes all three, and the loop tests each process's own parameter at run time:
    # two compiled versions of the loop, not one per combination of processes (there were
    # five in the test suite, about 18 s of compilation each for two robots).
    if not (random_readings or Hc[lk.H_NOISE] > 0.0 or Hc[lk.H_FRACTION] > 0.0):
        rng = noise_rng = speed_rng = None
    # Where each generator stands, to put back if the run starts over in Python.
    starts = [(g, g.bit_generator.state) for g in (rng, noise_rng, speed_rng) if g is not None]
    rows = sim.n_steps // sim.record_every + 2
    store = sim.store
    shapes: dict[str, tuple[int, ...]] = {
        "t": (), "object_pose": (3,), "robot_pose": (n, 3), "wheel_speeds": (n, k), "brake_commands": (n, k),
        "brake_torques": (n, k), "human_force": (2,), "kinetic_energy": (), "human_work": (), "dissipation": (),
        "desired_pose": (3,), "progress": (), "position_error": (), "lateral_error": (), "virtual_force": (n, 2),
        "brake_force": (n, 2), "feasible": (n,), "orientation_error": (),
    }
    rec = {key: store.empty((rows, *shape), np.bool_ if key == "feasible" else float) for key, shape in shapes.items()}
    cfeas = store.empty((sim.n_steps // sim.control_every + 2, n), np.bool_)
    tau_max = np.ascontiguousarray(p.max_brake_torques, dtype=float)
    bfw = np.ascontiguousarray(sim.plant._odo.body_from_wheels)
    chunk = sim.n_steps + 1 if progress is None else max(1, sim.n_steps // _CHUNKS)
    if store.mapped:
        # Mapped columns are released every few thousand samples, so the loop runs in chunks
        # of that many records (a chunk's call costs about a microsecond).
        chunk = min(chunk, RELEASE_ROWS * sim.record_every)
    loop = lk.loop_for(n, k)  # two robots of three wheels: the loop compiled for those counts
    i, code = 0, lk.RUNNING
    while code == lk.RUNNING:
        code, i = loop(
            i, min(i + chunk, sim.n_steps + 1), sim.n_steps, sim.control_every, sim.record_every, p.dt, sim._finish_s,
            model.s, model.body_inertia, model.wheel_jacobians, model.object_mass, model.object_inertia,
            model.handles, model.rolling, model.joint_damping, model.joint, model.has_damping,
            tau_max, p.brake_time_constant, fail_robot, fail_wheel, fail_zero, fail_value, fail_start, bfw,
            sens.encoder_counts, sens.joint_encoder_counts, rng, noise, sens.encoder_dropout,
            q, v, levels, torques, angles, ws, odo, energy,
            consts, path, grid, tables, scratch, last, hints, res, feasible, commands, Hc, hs, noise_rng, speed_rng,
            offset,
            DEFAULT_WINDOW, S, work, iwork, guess, pending, lw, liw, lbw,
            rec["t"], rec["object_pose"], rec["robot_pose"], rec["wheel_speeds"], rec["brake_commands"],
            rec["brake_torques"], rec["human_force"], rec["kinetic_energy"], rec["human_work"], rec["dissipation"],
            rec["desired_pose"], rec["progress"], rec["position_error"], rec["lateral_error"],
            rec["virtual_force"], rec["brake_force"], rec["feasible"],
            rec["orientation_error"], cfeas,
        )
        if code == lk.PLANT_STEP:
            # The compiled brake step left this step to the reference solver (daqp): take it
            # here, on the loop's own state, and go on compiled from the next step.
            out = velocity_step(model, q, v, levels, pending.reshape(1, 2), p.dt)
            energies = np.array([out.metric_energy_free, out.metric_energy_post, out.human_work,
                                 out.brake_dissipation, out.rolling_dissipation, out.joint_dissipation])
            lk.integrate(p.dt, out.velocity, out.impulses, out.wheel_speeds, energies, q, v, torques, angles, ws,
                         odo, energy, bfw, sens.encoder_counts, rng, float(noise[2]))  # the same None or generator
            guess[:] = NO_GUESS  # the next compiled step starts cold
            i, code = i + 1, lk.RUNNING
            continue
        if code == lk.RUNNING and store.mapped:
            for val in rec.values():
                store.release(val, int(S[lk.S_NREC]))
            store.release(cfeas, int(S[lk.S_NCTRL]))
        if code == lk.RUNNING and progress is not None:
            progress(i / sim.n_steps)
    if code != lk.DONE:
        for g, at in starts:  # the Python loop starts over with the same noise
            g.bit_generator.state = at
        return False
    _human_unpacked(sim, hs)
    n_rec, n_ctrl = int(S[lk.S_NREC]), int(S[lk.S_NCTRL])
    sim._adopt_records(rec, cfeas, n_rec, n_ctrl)  # the recorder trims them (in place, or a view)
    completed = S[lk.S_COMPLETED] != 0.0
    sim._end_compiled(i, completed, float(S[lk.S_FINISH]) if completed else None, float(S[lk.S_NOW]),
                      float(S[lk.S_DIST]), float(S[lk.S_LAT]), float(S[lk.S_HINT]), q, v, levels, torques,
                      angles, ws, odo, energy)
    if progress is not None:
        progress(1.0)
    return True
