"""The compiled control step of the ``distributed`` and ``capacity`` controllers.

:class:`FastStep` packs, once per controller, what the step needs from the plan (gains, the
robot's wheel map, attachments and the constants of the compensation, the path's pieces and
search grid, the robot's allocation table) and runs
:func:`passivebot._fast.control_kernels.control_step` on each observation: estimate,
reference, eqs. 16–30, speed limit and allocation in one call. The Python code of
:meth:`RobotController.step <passivebot.control.controllers.RobotController.step>` stays the
reference: :func:`build` returns None, and the controller keeps it, when numba is not enabled
or the case is not covered (a path with other pieces than lines and arcs, a heading table or
profile, other wheel counts, a subclass that changes the algorithm, an infinite moment
priority), and :meth:`FastStep.__call__` returns None for the steps it leaves to it (an
observation that is not float arrays and floats, or is invalid or non-finite; a non-finite
estimate or force; a diagnosed fault in force that ours' fault rule acts on,
:meth:`CapacityController.acted_faults <passivebot.control.ours.CapacityController.acted_faults>`).
The first step after a reset, without an arc length hint, takes the global nearest point
(:meth:`Path.nearest <passivebot.path.Path.nearest>` without a hint), the others the hinted
search.
"""

from __future__ import annotations

import math
import weakref
from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import control_kernels as ck
from passivebot._fast import entry_point
from passivebot.brakes import _one_problem
from passivebot.control.controllers import ControlOutput, DistributedController, RobotController
from passivebot.control.estimation import ObjectEstimate
from passivebot.control.ours import CapacityController, _moment_arm
from passivebot.control.paper import _lever_angle
from passivebot.control.plan import Reference
from passivebot.path import DEFAULT_WINDOW, Arc, CompositePath, Line, OrientationProfile, Path

if TYPE_CHECKING:
    from passivebot.observation import RobotObservation

__all__ = ["FastStep", "build", "pack_path"]

FloatArray = NDArray[np.float64]

_F64 = np.dtype(np.float64)
_FLOATS = (float, np.float64)
_ndarray = np.ndarray
_empty = np.empty
_new = object.__new__


def _piece(seg: Path) -> list[float] | None:
    """A line or an arc as the kernel's 7 floats (the attributes its scalar methods read)."""
    if type(seg) is Line:
        return [0.0, seg._ax, seg._ay, seg._tx, seg._ty, math.atan2(seg._t[1], seg._t[0]), seg.length]
    if type(seg) is Arc:
        return [1.0, float(seg._c[0]), float(seg._c[1]), seg._r, seg._sign, seg._a0, seg.length]
    return None


def pack_path(path: Path) -> tuple[FloatArray, FloatArray] | None:
    """``(table, grid)`` of a line, an arc or a composite of lines and arcs; None for any other path.

    The layout is that of :mod:`passivebot._fast.control_kernels`. Paths are immutable and
    the two arrays read-only, so they are packed once per path (every robot of every run on
    it shares them).
    """
    packed = _PACKED.get(path)
    if packed is None:
        packed = _pack_path(path)
        if packed is not None:
            _PACKED[path] = packed
    return packed


#: pack_path's tables by path (weakly: a path no longer used takes its table with it).
_PACKED: weakref.WeakKeyDictionary[Path, tuple[FloatArray, FloatArray]] = weakref.WeakKeyDictionary()


def _pack_path(path: Path) -> tuple[FloatArray, FloatArray] | None:
    if type(path) is CompositePath:
        segs: tuple[Path, ...] = path.segments
        offsets, shifts, composite = list(path._offsets_list), [float(x) for x in path._shift], 1.0
    elif type(path) in (Line, Arc):
        segs, offsets, shifts, composite = (path,), [0.0, path.length], [0.0], 0.0
    else:
        return None
    pieces = [_piece(seg) for seg in segs]
    if any(p is None for p in pieces):
        return None
    header = [0.0] * ck.P_OFFSETS
    header[ck.P_LENGTH] = path.length
    header[ck.P_CLOSED] = 1.0 if path.closed else 0.0
    header[ck.P_TURNING] = path.turning if path.closed else 0.0
    header[ck.P_NSEG] = float(len(segs))
    header[ck.P_COMPOSITE] = composite
    flat = header + offsets + shifts + [x for p in pieces for x in p]  # type: ignore[union-attr]
    table = np.array(flat, dtype=float)
    grid = np.array(path._cached_grid(), dtype=float)
    for a in (table, grid):
        a.setflags(write=False)
    return table, grid


def _heading_offset(orientation: object) -> float | None:
    """The constant offset of the desired heading to the tangent; None if it is not one."""
    if orientation is None:
        return 0.0
    if type(orientation) is OrientationProfile and orientation.mode in ("tangent", "offset"):
        return orientation.offset if orientation.mode == "offset" else 0.0
    return None


def build(ctrl: RobotController) -> FastStep | None:
    """The compiled step for ``ctrl``, or None when the reference code must run it (module docstring)."""
    import passivebot._fast as fast

    if not fast.ENABLED:
        return None
    cls = type(ctrl)
    mode = 0.0 if issubclass(cls, DistributedController) else 1.0 if issubclass(cls, CapacityController) else None
    if mode is None:
        return None
    own = DistributedController if mode == 0.0 else CapacityController
    for name, base in (("step", RobotController), ("_allocate", own if mode else RobotController),
                       ("all_virtual_forces", RobotController), ("virtual_force_world", own),
                       ("brake_target", own if mode else RobotController)):
        if getattr(cls, name) is not getattr(base, name):
            return None  # a subclass that changes the algorithm keeps the reference
    priority = float(getattr(ctrl, "moment_priority", 0.0))
    plan, robot = ctrl.plan, ctrl.robot
    offset = _heading_offset(plan.orientation)
    packed = pack_path(plan.path)
    kernels = _one_problem(robot)
    if offset is None or packed is None or kernels is None or plan.n_robots > 128 or not math.isfinite(priority):
        return None
    # With numba the robot's kernels hold its table as an array (brakes._one_problem).
    return FastStep(ctrl, mode, priority, offset, packed, cast(FloatArray, kernels[1]))


class FastStep:
    """One controller's packed constants and buffers, and its compiled step.

    Parameters
    ----------
    ctrl : RobotController
        A ``distributed`` or ``capacity`` controller (:func:`build` decides).
    mode : float
        0 for the paper's compensation, 1 for ours.
    priority : float
        The moment priority of ours (finite).
    offset : float
        Desired heading minus the tangent heading, rad.
    packed : tuple of ndarray
        :func:`pack_path` of the plan's path.
    table : ndarray
        The robot's allocation table (:func:`passivebot.brakes._packed_table`).
    """

    def __init__(self, ctrl: RobotController, mode: float, priority: float, offset: float,
                 packed: tuple[FloatArray, FloatArray], table: FloatArray) -> None:
        plan, k, n = ctrl.plan, ctrl.index, ctrl.plan.n_robots
        C = np.zeros(ck.C_ROBOTS + 7 * n)
        C[ck.C_N], C[ck.C_INDEX], C[ck.C_MODE], C[ck.C_VEPS] = n, k, mode, plan.v_eps
        C[ck.C_KP : ck.C_KP + 4] = plan.kp.ravel()
        C[ck.C_KD : ck.C_KD + 4] = plan.kd.ravel()
        C[ck.C_PINV : ck.C_PINV + 9] = ctrl.robot.body_from_wheels.ravel()
        limit = plan.speed_limit
        if limit is not None:
            C[ck.C_LIMIT], C[ck.C_LIMIT_SPEED] = 1.0, limit.speed
            C[ck.C_LIMIT_NEGC] = -(limit.mass * limit.deceleration / n)  # SpeedLimit.braking_force
        C[ck.C_PRIORITY], C[ck.C_HEADING_OFFSET], C[ck.C_HAS_OFFSET] = priority, offset, 1.0 if offset else 0.0
        C[ck.C_WINDOW] = DEFAULT_WINDOW
        # The plan-only constants of eqs. 22–28 and of ours, by the reference's own numpy code.
        r_re = plan.r_re
        p = _moment_arm(r_re)
        arm = np.linalg.norm(p, axis=-1)
        th = _lever_angle(r_re)
        C[ck.C_ARM : ck.C_ARM + 2] = _moment_arm(r_re[k])
        blocks = (plan.attachments.ravel(), np.linalg.norm(r_re, axis=-1), np.cos(th), np.sin(th),
                  (p / np.where(arm > 0.0, arm, 1.0)[..., None]).ravel())
        C[ck.C_ROBOTS :] = np.concatenate(blocks)
        C.setflags(write=False)
        self.consts = C
        self.path, self.grid = packed
        self.table = table
        self.scratch = np.zeros(ck.scratch_size(n))
        self.kernel = entry_point(ck.control_step)
        self.n = n
        # The paper's controller ignores faults; ours leaves to the reference step only those
        # its fault rule acts on.
        faults = cast(CapacityController, ctrl).acted_faults() if mode else ()
        self.fault_at = min((f.at for f in faults), default=math.inf)

    def __call__(self, ctrl: RobotController, obs: RobotObservation) -> ControlOutput | None:
        """The step's output, with the controller's state advanced; None: run the reference step."""
        w, od, joint, t = obs.wheel_speeds, obs.odometry, obs.joint_angle, obs.t
        if not (
            type(w) is _ndarray and type(od) is _ndarray and w.dtype == _F64 and od.dtype == _F64
            and w.ndim == 1 and od.ndim == 1 and type(joint) in _FLOATS and type(t) in _FLOATS
            and obs.valid is True
        ):
            return None
        if t >= self.fault_at:
            return None
        hint = ctrl._s_hint
        if hint is None:
            hint = math.nan  # the kernel's global search
        est = ctrl._estimator
        last = est._last
        res = _empty(9)
        if last is None:
            code = self.kernel(self.consts, self.path, self.grid, self.table, od, w, joint, t, 0.0, 0.0, False,
                               hint, self.scratch, res)
        else:
            code = self.kernel(self.consts, self.path, self.grid, self.table, od, w, joint, t, last[0], last[1],
                               True, hint, self.scratch, res)
        if code > 1:  # UNUSABLE, NONFINITE_FORCE, FALLBACK: the reference step decides, state untouched
            return None
        est._last = (float(t), float(joint))
        ctrl._s_hint = float(self.scratch[ck.E_S])
        ctrl._pending = self
        res.setflags(write=False)
        out = _new(ControlOutput)  # filled without the frozen dataclass's five object.__setattr__
        d = out.__dict__
        d["commands"], d["virtual_force"], d["brake_force"], d["assist"] = res[0:3], res[3:5], res[5:7], res[7:9]
        d["feasible"] = code == 1
        return out

    def estimate_and_reference(self) -> tuple[ObjectEstimate, Reference]:
        """The last step's estimate and reference, as the reference step records them."""
        e, n = self.scratch, self.n

        def block(i: int) -> FloatArray:
            start = ck.E_ROBOTS + 2 * n * i
            return e[start : start + 2 * n].reshape(n, 2).copy()

        est = ObjectEstimate(
            position=e[ck.E_POS : ck.E_POS + 2].copy(), heading=float(e[ck.E_HEADING]),
            velocity=e[ck.E_VEL : ck.E_VEL + 2].copy(), rate=float(e[ck.E_RATE]), robot_positions=block(0),
            robot_velocities=block(1), own_yaw=float(e[ck.E_YAW]), own_body_velocity=e[ck.E_NU : ck.E_NU + 3].copy(),
        )
        ref = Reference(
            s=float(e[ck.E_S]), point=e[ck.E_POINT : ck.E_POINT + 2].copy(), heading=float(e[ck.E_REF_HEADING]),
            s_dot=float(e[ck.E_SDOT]), heading_rate=float(e[ck.E_REF_RATE]), robot_positions=block(2),
            robot_velocities=block(3),
        )
        return est, ref

