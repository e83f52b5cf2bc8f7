"""An independent second integrator: regularised dry friction and a stiff ODE solver.

The brake torque on wheel ``i`` is smoothed to ``tau_i = -c_i tanh(phi_dot_i / eps)`` and the
equations of motion ``M(q) q_ddot + c(q, q_dot) = Q_h + W^T tau - D q_dot`` are integrated by
:func:`scipy.integrate.solve_ivp` with an implicit method (Radau by default). It shares the model
(``M``, ``c``, ``W``) with the time stepper but nothing of its friction treatment, so agreement
of the two as ``h, eps -> 0`` checks the velocity-level brake QP. The state also carries the
cumulative human work and dissipation, so its own energy balance can be checked.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array, check_positive
from passivebot.plant.model import PlantModel
from passivebot.plant.params import PlantParams

__all__ = ["RegularisedSolution", "regularised_dynamics", "simulate_regularised"]

FloatArray = NDArray[np.float64]
TimeFunction = Callable[[float], ArrayLike]


@dataclass(frozen=True)
class RegularisedSolution:
    """Trajectory of the regularised model.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Times, s.
    q, v : ndarray, shape (T, N)
        Configuration and velocity.
    human_work, dissipation : ndarray, shape (T,)
        Cumulative human work and dissipation (brakes, rolling, joints), J.
    kinetic_energy : ndarray, shape (T,)
        ``½ v^T M(q) v``, J.
    """

    t: FloatArray
    q: FloatArray
    v: FloatArray
    human_work: FloatArray
    dissipation: FloatArray
    kinetic_energy: FloatArray


def _as_function(name: str, value: ArrayLike | TimeFunction, shape: tuple[int, ...]) -> TimeFunction:
    if callable(value):
        return value
    arr = check_array(name, value)
    if arr.shape != shape:
        raise ValueError(f"{name}: must have shape {shape}, got shape {arr.shape}")
    return lambda t: arr


def regularised_dynamics(
    model: PlantModel, q: FloatArray, v: FloatArray, levels: FloatArray, forces: FloatArray, eps: float
) -> tuple[FloatArray, float, float]:
    """Acceleration (N,), human power and dissipated power (W) of the regularised model.

    Parameters
    ----------
    model : PlantModel
    q, v : ndarray, shape (N,)
    levels : ndarray, shape (n, k)
        Brake levels ``c`` (N m); torque ``-c tanh(phi_dot / eps)``.
    forces : ndarray, shape (H, 2)
        World forces at the handles, N.
    eps : float
        Regularisation speed, rad/s.
    """
    asm = model.assemble(q, v)
    W = asm.wheel_map
    ws = W @ v
    tau = -levels.reshape(-1) * np.tanh(ws / eps)
    Qh = model.human_generalized_force(q, forces)
    D = model.damping_matrix(W)
    Q = Qh + W.T @ tau - D @ v - asm.velocity_terms
    acc = np.asarray(np.linalg.solve(asm.mass_matrix, Q), dtype=float)
    return acc, float(Qh @ v), float(-tau @ ws + v @ D @ v)


def simulate_regularised(
    params: PlantParams,
    t_end: float,
    *,
    q0: ArrayLike | None = None,
    v0: ArrayLike | None = None,
    brake_levels: ArrayLike | TimeFunction = 0.0,
    human_forces: ArrayLike | TimeFunction | None = None,
    eps: float = 1e-3,
    method: str = "Radau",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    t_eval: ArrayLike | None = None,
) -> RegularisedSolution:
    """Integrate the regularised-friction model from ``0`` to ``t_end``.

    Parameters
    ----------
    params : PlantParams
    t_end : float
        Final time, s (> 0).
    q0, v0 : array-like, shape (N,), optional
        Initial state (default zero).
    brake_levels : array-like (n, k) or callable ``t -> (n, k)``
        Brake levels (N m); a scalar is broadcast to every brake.
    human_forces : array-like (H, 2) or callable ``t -> (H, 2)``, optional
        World forces at the handles (default zero), N.
    eps : float
        Regularisation speed of ``tanh``, rad/s (> 0).
    method : {"Radau", "BDF", "LSODA"}
        Stiff solver of :func:`scipy.integrate.solve_ivp`.
    rtol, atol : float
        Solver tolerances.
    t_eval : array-like, optional
        Output times (default: the solver's steps).

    Raises
    ------
    TypeError
        If ``params`` is not a :class:`PlantParams`.
    ValueError
        On a non-positive ``t_end`` or ``eps``, an unknown ``method``, or a state, brake level
        or force array of the wrong shape or not finite.
    """
    if not isinstance(params, PlantParams):
        raise TypeError(f"params: must be a PlantParams, got {type(params).__name__}")
    t_end = check_positive("t_end", t_end)
    eps = check_positive("eps", eps)
    if method not in ("Radau", "BDF", "LSODA"):
        raise ValueError(f"method: must be 'Radau', 'BDF' or 'LSODA', got {method!r}")
    model = PlantModel(params)
    N, shape = model.N, (model.n, model.k)
    q = np.zeros(N) if q0 is None else check_array("q0", q0)
    v = np.zeros(N) if v0 is None else check_array("v0", v0)
    if q.shape != (N,) or v.shape != (N,):
        raise ValueError(f"q0, v0: must have shape ({N},), got shapes {q.shape} and {v.shape}")
    if not callable(brake_levels) and np.ndim(brake_levels) == 0:
        brake_levels = np.full(shape, float(np.asarray(brake_levels)))
    levels_fn = _as_function("brake_levels", brake_levels, shape)
    H = len(params.handles)
    forces_fn = _as_function("human_forces", np.zeros((H, 2)) if human_forces is None else human_forces, (H, 2))

    def rhs(t: float, y: FloatArray) -> FloatArray:
        acc, p_h, p_d = regularised_dynamics(
            model,
            y[:N],
            y[N : 2 * N],
            np.asarray(levels_fn(t), dtype=float),
            np.asarray(forces_fn(t), dtype=float),
            eps,
        )
        return np.concatenate([y[N : 2 * N], acc, [p_h, p_d]])

    y0 = np.concatenate([q, v, [0.0, 0.0]])
    te = None if t_eval is None else np.asarray(t_eval, dtype=float)
    # Imported here: scipy.integrate costs ~50 MB of RSS in every simulation that imports the
    # plant, and only this cross-check uses it.
    from scipy.integrate import solve_ivp

    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=atol, t_eval=te)
    if not sol.success:
        raise RuntimeError(f"regularised ODE: solver failed: {sol.message}")
    Y = sol.y.T
    qs, vs = Y[:, :N], Y[:, N : 2 * N]
    ke = np.array([model.kinetic_energy(qi, vi) for qi, vi in zip(qs, vs, strict=True)])
    return RegularisedSolution(
        t=np.asarray(sol.t), q=qs, v=vs, human_work=Y[:, 2 * N], dissipation=Y[:, 2 * N + 1], kinetic_energy=ke
    )
