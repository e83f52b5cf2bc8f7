"""One time step of the plant at the velocity level (semi-implicit Euler with dry friction).

Scheme, with step ``h``, brake levels ``c`` (N m) and the step metric ``A = M(q) + h D(q)``
(viscous rolling and joint losses implicit, for stability):

1. free velocity ``v_f = A^-1 (M v + h (Q_h - c(q, v)))``;
2. brake impulses ``lambda`` with ``|lambda_i| <= h c_i`` minimising ``½ ||v+ - v_f||²_A``,
   ``v+ = v_f + A^-1 W^T lambda`` (:mod:`passivebot.plant.brake_qp`);
3. ``q+ = q + h v+``; wheel angles ``phi+ = phi + h W(q) v+``; applied torques ``lambda / h``.

Energy bookkeeping, all with the post-step velocity ``v+`` (the impulse-work form that matches
the scheme): human work ``h Q_h . v+``, brake dissipation ``-lambda . W v+`` (>= 0), rolling
``h Σ b phi_dot+²``, joint ``h Σ d (psi_dot+ - theta_dot+)²``. Then, per step,
``T+ - T = work - dissipation - ½ ||v+ - v||²_M + O(h² |v|³)``: the numerical dissipation
``½ ||Δv||²_M`` is O(h²) per step, so the balance closes to O(h) over a fixed time.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import ENABLED as FAST
from passivebot._fast import entry_point
from passivebot._fast.brake_kernels import NO_GUESS, OK, velocity_step_kernel, work_sizes
from passivebot._fast.plant_kernels import step_energies, step_matrices
from passivebot.plant.brake_qp import solve_brake_impulses, spd_solve
from passivebot.plant.model import PlantModel
from passivebot.plant.params import BrakeFailure

__all__ = ["StepOutput", "brake_levels", "velocity_step"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def brake_levels(
    previous: FloatArray,
    commands: FloatArray,
    t: float,
    dt: float,
    time_constant: float,
    failures: tuple[BrakeFailure, ...],
) -> FloatArray:
    """Brake levels (n, k) during the step from ``t`` to ``t + dt`` (N m).

    First-order lag ``T c_dot = u - c``, discretised exactly for a command held over the step:
    ``c+ = c + (1 - exp(-dt / T)) (u - c)`` (``T = 0``: ``c+ = u``). A failed brake ignores
    its command from its ``start_time`` on.

    Parameters
    ----------
    previous, commands : ndarray, shape (n, k)
        Levels at ``t`` and commanded magnitudes, N m.
    t, dt, time_constant : float
        Step start, step, lag time constant, s.
    failures : tuple of BrakeFailure
    """
    if time_constant == 0.0:
        levels = commands.copy()
    else:
        levels = previous + -math.expm1(-dt / time_constant) * (commands - previous)
    for f in failures:
        if t >= f.start_time:
            levels[f.robot, f.wheel] = 0.0 if f.mode == "stuck_zero" else f.value
    return levels


@dataclass(frozen=True)
class StepOutput:
    """What one velocity step produces.

    Attributes
    ----------
    velocity : ndarray, shape (N,)
        ``v+``.
    free_velocity : ndarray, shape (N,)
        ``v_f`` (all forces but the brakes).
    impulses : ndarray, shape (n k,)
        Brake impulses ``lambda``, N m s.
    wheel_speeds : ndarray, shape (n k,)
        ``W(q) v+``, rad/s (the speed over the step; what encoders measure as ``Δphi / h``).
    sticking : ndarray of bool, shape (n k,)
        Wheels held by their brakes.
    metric_energy_free, metric_energy_post : float
        ``½ ||v_f||²_A`` and ``½ ||v+||²_A`` (J): the brake step never increases it.
    human_work, brake_dissipation, rolling_dissipation, joint_dissipation : float
        Energy increments of the step, J.
    """

    velocity: FloatArray
    free_velocity: FloatArray
    impulses: FloatArray
    wheel_speeds: FloatArray
    sticking: BoolArray
    metric_energy_free: float
    metric_energy_post: float
    human_work: float
    brake_dissipation: float
    rolling_dissipation: float
    joint_dissipation: float


def velocity_step(
    model: PlantModel,
    q: FloatArray,
    v: FloatArray,
    levels: FloatArray,
    human_forces: FloatArray,
    dt: float,
) -> StepOutput:
    """Advance the velocity by one step (module docstring); ``q`` is not updated here.

    Parameters
    ----------
    model : PlantModel
    q, v : ndarray, shape (N,)
        Configuration and velocity at the step start.
    levels : ndarray, shape (n, k)
        Brake levels ``c`` (magnitudes, N m) during the step.
    human_forces : ndarray, shape (H, 2)
        World-frame forces at the handle points, N, held over the step.
    dt : float
        Step ``h``, s.
    """
    if FAST:
        out = _compiled_step(model, q, v, levels, human_forces, dt)
        if out is not None:
            return out
    return reference_step(model, q, v, levels, human_forces, dt)


_KERNEL = entry_point(velocity_step_kernel)
_F64 = np.dtype(np.float64)
# Per model: its constants in the kernel's types, and the workspace sizes.
_CONSTANTS: weakref.WeakKeyDictionary[PlantModel, tuple[Any, ...]] = weakref.WeakKeyDictionary()


def _constants(model: PlantModel) -> tuple[Any, ...]:
    c = _CONSTANTS.get(model)
    if c is None:
        def f64(a: Any, ndim: int) -> FloatArray:
            out = np.ascontiguousarray(a, dtype=float)
            if out.ndim != ndim:
                raise ValueError(f"model constant of shape {out.shape}: expected {ndim} dimensions")
            return out

        c = _CONSTANTS[model] = (
            f64(model.s, 2), f64(model.body_inertia, 3), f64(model.wheel_jacobians, 3), float(model.object_mass),
            float(model.object_inertia), f64(model.handles, 2), f64(model.rolling, 1), f64(model.joint_damping, 2),
            f64(model.joint, 1), bool(model.has_damping), work_sizes(model.n, model.k),
        )
    return c


def _compiled_step(
    model: PlantModel, q: FloatArray, v: FloatArray, levels: FloatArray, human_forces: FloatArray, dt: float
) -> StepOutput | None:
    """:func:`velocity_step` by :func:`passivebot._fast.brake_kernels.velocity_step_kernel`; None: use the reference.

    The kernel is called without numba's type dispatch, so the arguments are checked here to be
    exactly of its signature (float64, right number of dimensions, plain ndarrays). It is called
    cold (``guess`` all ``NO_GUESS``): a guess kept between calls would have to live with the
    state it was found for (a model is shared by plants, tests and threads stepping unrelated
    states), and the warm start only saves about 2 us here against some 15 us of Python around
    the call; a compiled loop that owns its state keeps one (the kernel's docstring).
    """
    s, inertia, jac, mass, yaw, handles, rolling, damping, joint, damped, (nf, ni) = _constants(model)
    f = human_forces
    if not (type(f) is np.ndarray and f.dtype == _F64):
        f = np.asarray(human_forces, dtype=float)
    lv = levels.reshape(-1)
    N, m = model.N, model.n * model.k
    if not (type(q) is np.ndarray and type(v) is np.ndarray and type(lv) is np.ndarray and q.dtype == _F64
            and v.dtype == _F64 and lv.dtype == _F64 and q.shape == (N,) and v.shape == (N,) and lv.shape == (m,)
            and f.shape == handles.shape):
        return None
    vp, vf, lam, ws, en = np.empty(N), np.empty(N), np.empty(m), np.empty(m), np.empty(6)
    stick = np.empty(m, dtype=bool)
    status = _KERNEL(q, v, lv, f, float(dt), s, inertia, jac, mass, yaw, handles, rolling, damping, joint, damped,
                     vp, vf, lam, ws, stick, en, np.empty(nf), np.empty(ni, dtype=np.int64),
                     np.full(m, NO_GUESS, dtype=np.int64))
    if status != OK:
        return None  # the reference solves this step (and raises if A is not positive definite)
    e = en.tolist()
    return StepOutput(
        velocity=vp,
        free_velocity=vf,
        impulses=lam,
        wheel_speeds=ws,
        sticking=stick,
        metric_energy_free=e[0],
        metric_energy_post=e[1],
        human_work=e[2],
        brake_dissipation=e[3],
        rolling_dissipation=e[4],
        joint_dissipation=e[5],
    )


def reference_step(
    model: PlantModel,
    q: FloatArray,
    v: FloatArray,
    levels: FloatArray,
    human_forces: FloatArray,
    dt: float,
) -> StepOutput:
    """:func:`velocity_step` by numpy, LAPACK and daqp (the reference; also the compiled step's fallback)."""
    if FAST:
        # The same matrices in one compiled pass (agrees with the numpy form to rounding).
        M, A, W, Qh, rhs0 = step_matrices(
            q, v, model.s, model.body_inertia, model.wheel_jacobians, model.object_mass, model.object_inertia,
            model.handles, np.ascontiguousarray(human_forces, dtype=float), model.rolling, model.joint_damping,
            dt, model.has_damping,
        )
    else:
        asm = model.assemble(q, v)
        M, W = asm.mass_matrix, asm.wheel_map
        A = M + dt * model.damping_matrix(W) if model.has_damping else M
        Qh = model.human_generalized_force(q, human_forces)
        rhs0 = M @ v + dt * (Qh - asm.velocity_terms)
    # One Cholesky solve gives v_f and A^-1 W^T (the brake QP's Hessian factor) together.
    rhs = np.empty((model.N, 1 + W.shape[0]), order="F")  # LAPACK order: no copy
    rhs[:, 0] = rhs0
    rhs[:, 1:] = W.T
    sol_f = spd_solve(A, rhs)
    v_free = sol_f[:, 0]
    sol = solve_brake_impulses(A, W, v_free, dt * levels.reshape(-1), A_inv_Wt=sol_f[:, 1:])
    vp = sol.velocity
    ws = sol.wheel_speeds
    if FAST:
        e_free, e_post, work, brake, rolling, joint = step_energies(
            A, v_free, vp, Qh, sol.impulses, ws, model.rolling, model.joint, dt, model.has_damping
        )
    else:
        jr = model.joint_rates(vp) if model.has_damping else vp
        e_free, e_post = float(0.5 * v_free @ (A @ v_free)), float(0.5 * vp @ (A @ vp))
        work, brake = float(dt * Qh @ vp), float(-sol.impulses @ ws)
        rolling = float(dt * (model.rolling @ (ws * ws))) if model.has_damping else 0.0
        joint = float(dt * (model.joint @ (jr * jr))) if model.has_damping else 0.0
    return StepOutput(
        velocity=vp,
        free_velocity=v_free,
        impulses=sol.impulses,
        wheel_speeds=ws,
        sticking=sol.sticking,
        metric_energy_free=e_free,
        metric_energy_post=e_post,
        human_work=work,
        brake_dissipation=brake,
        rolling_dissipation=rolling,
        joint_dissipation=joint,
    )
