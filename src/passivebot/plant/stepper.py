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
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import ENABLED as FAST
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
