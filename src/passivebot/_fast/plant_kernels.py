"""The plant's per-step matrices in one compiled pass (see :mod:`passivebot.plant.model`).

:func:`step_matrices` computes, from ``(q, q_dot)`` and the human forces, what one velocity step
needs before the brake QP: ``M(q)``, the step metric ``A = M + h D``, ``W(q)``, ``Q_h`` and the
free-velocity right-hand side ``M q_dot + h (Q_h - c(q, q_dot))``. It is the same algebra as
``PlantModel.assemble`` / ``damping_matrix`` / ``human_generalized_force`` (whose docstrings hold
the derivations), written as loops over the few non-zeros of ``B_k`` so it compiles to a few
hundred floating-point operations instead of two dozen numpy calls.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import jit, jit_bare, jit_inline, view2d

__all__ = ["kinetic_energy", "odometry_step", "step_energies", "step_matrices", "step_matrices_into"]

FloatArray = NDArray[np.float64]


@jit
def step_matrices(
    q: FloatArray,
    v: FloatArray,
    attachments: FloatArray,
    body_inertia: FloatArray,
    wheel_jacobians: FloatArray,
    object_mass: float,
    object_inertia: float,
    handles: FloatArray,
    forces: FloatArray,
    rolling: FloatArray,
    joint_damping: FloatArray,
    dt: float,
    damped: bool,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """``M``, ``A``, ``W``, ``Q_h`` and ``rhs`` of one step.

    Parameters
    ----------
    q, v : ndarray, shape (N,)
        Configuration and velocity, ``N = n + 3``.
    attachments : ndarray, shape (n, 2)
        ``s_k`` in the object frame, m.
    body_inertia : ndarray, shape (n, 3, 3)
        ``M_b,k`` (kg, kg m²).
    wheel_jacobians : ndarray, shape (n, k, 3)
        ``J_w,k``.
    object_mass, object_inertia : float
        kg, kg m².
    handles, forces : ndarray, shape (H, 2)
        Handle points (object frame, m) and world forces there (N).
    rolling : ndarray, shape (n k,)
        Rolling resistance per wheel, N m s.
    joint_damping : ndarray, shape (N, N)
        ``Σ_k d_k g_k g_k^T`` (constant).
    dt : float
        Step ``h``, s.
    damped : bool
        Include ``h D`` in ``A`` (viscous losses implicit).

    Returns
    -------
    M, A : ndarray, shape (N, N)
    W : ndarray, shape (n k, N)
    Qh : ndarray, shape (N,)
    rhs : ndarray, shape (N,)
        ``M v + h (Q_h - c(q, v))``.
    """
    n = attachments.shape[0]
    N = n + 3
    M = np.empty((N, N))
    A = np.empty((N, N))
    W = np.empty((n * wheel_jacobians.shape[1], N))
    Qh = np.empty(N)
    rhs = np.empty(N)
    step_matrices_into(q, v, attachments, body_inertia, wheel_jacobians, object_mass, object_inertia, handles,
                       forces, rolling, joint_damping, dt, damped, M, A, W, Qh, rhs, np.empty(N + 9 * n + 24),
                       math.cos(q[2]), math.sin(q[2]))
    return M, A, W, Qh, rhs


@jit_inline
def step_matrices_into(
    q: FloatArray,
    v: FloatArray,
    attachments: FloatArray,
    body_inertia: FloatArray,
    wheel_jacobians: FloatArray,
    object_mass: float,
    object_inertia: float,
    handles: FloatArray,
    forces: FloatArray,
    rolling: FloatArray,
    joint_damping: FloatArray,
    dt: float,
    damped: bool,
    M: FloatArray,
    A: FloatArray,
    W: FloatArray,
    Qh: FloatArray,
    rhs: FloatArray,
    scratch: FloatArray,
    ct: float,
    st: float,
    n: int = 0,
    kw: int = 0,
) -> None:
    """:func:`step_matrices` written into caller buffers (no allocation; the same values bit for bit).

    ``M``, ``A`` (N, N), ``W`` (n k, N), ``Qh``, ``rhs`` (N,) are overwritten; ``scratch`` is a
    float array of at least ``N + 9 n + 24`` elements (``c(q, v)``, the blocks ``b_k`` of
    ``B_k``, and two 3 x 4 temporaries). ``ct``, ``st`` are ``cos q[2]``, ``sin q[2]``: the
    closed loop computes them once a step for the pusher and for this. ``n``, ``kw``: the robot
    and wheel counts, 0 (the default) to read them from ``attachments`` and ``wheel_jacobians``
    (:data:`passivebot._fast.loop_kernels.FIXED_N`: a loop compiled for fixed counts passes constants).

    The products ``B_k`` (3 x 4 over columns 0, 1, 2, 3 + k) enters are summed without their
    exact zeros (``B_k[2, :3]`` and ``B_k[:2, 3]``) and its one exact 1 (``B_k[2, 3]``), which
    leaves every sum bit for bit: a sum that starts at +0.0 is never -0.0 (in round-to-nearest
    ``x + y`` is -0.0 only if both are), so adding a finite number times 0.0 (+-0.0) changes
    nothing, and ``x * 1.0 == x``. It skips about half the multiplications of ``M`` and ``W``.
    """
    if n == 0:
        n, kw = attachments.shape[0], wheel_jacobians.shape[1]
    N = n + 3
    thd = v[2]
    c = scratch[:N]
    b = view2d(scratch, N, 3 * n, 3)  # the blocks b_k (3, 3) stacked: b_k[r, j] = b[3 k + r, j]
    Bk = view2d(scratch, N + 9 * n, 3, 4)
    IB = view2d(scratch, N + 9 * n + 12, 3, 4)
    # B_k (3, N) has non-zeros in columns 0, 1, 2 (rows 0-1) and 3 + k (row 2): keep its
    # 3 x 3 block b_k over columns (0, 1, 2); column 3 + k of row 2 is 1.
    b[:] = 0.0
    for k in range(n):
        psi = q[3 + k]
        cp, sp = math.cos(psi), math.sin(psi)
        # R(theta - psi) from the two angles' own cosines and sines (the angle-difference
        # identities: two sincos calls a robot saved, within 2 ulp of cos/sin(theta - psi)).
        cb, sb = ct * cp + st * sp, st * cp - ct * sp
        jx, jy = -attachments[k, 1], attachments[k, 0]
        b[3 * k, 0], b[3 * k, 1], b[3 * k, 2] = cp, sp, cb * jx - sb * jy
        b[3 * k + 1, 0], b[3 * k + 1, 1], b[3 * k + 1, 2] = -sp, cp, sb * jx + cb * jy
    M[:, :] = 0.0
    M[0, 0] += object_mass
    M[1, 1] += object_mass
    M[2, 2] += object_inertia
    c[:] = 0.0
    W[:, :] = 0.0
    # With damping, A first accumulates D = W^T diag(rolling) W (below).
    A[:, :] = 0.0
    for k in range(n):
        I = body_inertia[k]
        # Full rows of B_k as 4 columns: (0, 1, 2, 3 + k).
        Bk[:, :] = 0.0
        for r in range(2):
            for j in range(3):
                Bk[r, j] = b[3 * k + r, j]
        Bk[2, 3] = 1.0
        cols = (0, 1, 2, 3 + k)
        # IB = I B_k: column j < 3 from B_k's rows 0-1 (row 2 is 0 there), column 3 from its
        # row 2 alone (1; rows 0-1 are 0): the sums 0 + t0 + t1 (+ I[r, 2] * 0) and 0 + I[r, 2] * 1.
        for r in range(3):
            for j in range(3):
                IB[r, j] = (0.0 + I[r, 0] * Bk[0, j]) + I[r, 1] * Bk[1, j]
            IB[r, 3] = 0.0 + I[r, 2]
        # B_k^T IB: rows i < 3 of B_k^T from B_k's rows 0-1, row 3 from its row 2 (the 1).
        for i in range(3):
            for j in range(4):
                M[cols[i], cols[j]] += (0.0 + Bk[0, i] * IB[0, j]) + Bk[1, i] * IB[1, j]
        for j in range(4):
            M[cols[3], cols[j]] += 0.0 + IB[2, j]
        for w in range(kw):
            wj = wheel_jacobians[k, w]
            for j in range(3):
                W[k * kw + w, cols[j]] = (0.0 + wj[0] * Bk[0, j]) + wj[1] * Bk[1, j]
            W[k * kw + w, cols[3]] = 0.0 + wj[2]
        if damped:
            # Wheel rows of robot k are 0 outside its 4 columns, so the other terms of
            # D[i, j] = sum_r W[r, i] rolling[r] W[r, j] are exact zeros: adding only these,
            # in the order of r, gives the full sum bit for bit.
            for w in range(kw):
                r = k * kw + w
                for i in range(4):
                    wr = W[r, cols[i]] * rolling[r]
                    for j in range(4):
                        A[cols[i], cols[j]] += wr * W[r, cols[j]]
        # Velocity-product terms: nu = B v; B_dot v top rows J(-psi_dot nu_xy + theta_dot² R(theta - psi) J s).
        pd = v[3 + k]
        nu0 = Bk[0, 0] * v[0] + Bk[0, 1] * v[1] + Bk[0, 2] * thd
        nu1 = Bk[1, 0] * v[0] + Bk[1, 1] * v[1] + Bk[1, 2] * thd
        nu2 = pd
        a0 = thd * thd * Bk[0, 2] - pd * nu0
        a1 = thd * thd * Bk[1, 2] - pd * nu1
        x1 = (-a1, a0, 0.0)
        p0 = I[0, 0] * nu0 + I[0, 1] * nu1 + I[0, 2] * nu2
        p1 = I[1, 0] * nu0 + I[1, 1] * nu1 + I[1, 2] * nu2
        g0 = I[0, 0] * x1[0] + I[0, 1] * x1[1] + I[0, 2] * x1[2] - pd * p1
        g1 = I[1, 0] * x1[0] + I[1, 1] * x1[1] + I[1, 2] * x1[2] + pd * p0
        g2 = I[2, 0] * x1[0] + I[2, 1] * x1[1] + I[2, 2] * x1[2] + (nu0 * p1 - nu1 * p0)
        for j in range(4):
            c[cols[j]] += Bk[0, j] * g0 + Bk[1, j] * g1 + Bk[2, j] * g2
    for i in range(N):
        for j in range(N):
            A[i, j] = M[i, j] + dt * (A[i, j] + joint_damping[i, j]) if damped else M[i, j]
    Qh[:] = 0.0
    for h in range(handles.shape[0]):
        rx = ct * handles[h, 0] - st * handles[h, 1]
        ry = st * handles[h, 0] + ct * handles[h, 1]
        Qh[0] += forces[h, 0]
        Qh[1] += forces[h, 1]
        Qh[2] += rx * forces[h, 1] - ry * forces[h, 0]
    for i in range(N):
        acc = 0.0
        for j in range(N):
            acc += M[i, j] * v[j]
        rhs[i] = acc + dt * (Qh[i] - c[i])


@jit_bare
def kinetic_energy(q: FloatArray, v: FloatArray, attachments: FloatArray, body_inertia: FloatArray,
                   object_mass: float, object_inertia: float) -> float:
    """``T = ½ q_dot^T M(q) q_dot`` (``PlantModel.kinetic_energy``) without forming ``M``.

    ``M = diag(m_o, m_o, I_o) + Σ_k B_k^T M_b,k B_k`` (:func:`step_matrices`), so ``T`` is the
    object's ``½ m_o |v_o|² + ½ I_o theta_dot²`` plus each robot's ``½ nu_k^T M_b,k nu_k`` with
    ``nu_k = B_k q_dot`` (its body-frame velocity): the same value as the matrix form, to
    rounding, in a tenth of its operations and with no allocation (the closed loop records it).
    """
    theta, thd = q[2], v[2]
    ct, st = math.cos(theta), math.sin(theta)
    t = object_mass * (v[0] * v[0] + v[1] * v[1]) + object_inertia * (thd * thd)
    for k in range(attachments.shape[0]):
        psi = q[3 + k]
        cp, sp = math.cos(psi), math.sin(psi)
        # R(theta - psi) from the two angles' own cosines and sines (the angle-difference
        # identities: two sincos calls a robot saved, within 2 ulp of cos/sin(theta - psi)).
        cb, sb = ct * cp + st * sp, st * cp - ct * sp
        jx, jy = -attachments[k, 1], attachments[k, 0]
        nu0 = cp * v[0] + sp * v[1] + (cb * jx - sb * jy) * thd
        nu1 = -sp * v[0] + cp * v[1] + (sb * jx + cb * jy) * thd
        nu2 = v[3 + k]
        t += (nu0 * (body_inertia[k, 0, 0] * nu0 + body_inertia[k, 0, 1] * nu1 + body_inertia[k, 0, 2] * nu2)
              + nu1 * (body_inertia[k, 1, 0] * nu0 + body_inertia[k, 1, 1] * nu1 + body_inertia[k, 1, 2] * nu2)
              + nu2 * (body_inertia[k, 2, 0] * nu0 + body_inertia[k, 2, 1] * nu1 + body_inertia[k, 2, 2] * nu2))
    return 0.5 * t


@jit_inline
def step_energies(
    A: FloatArray,
    v_free: FloatArray,
    vp: FloatArray,
    Qh: FloatArray,
    impulses: FloatArray,
    ws: FloatArray,
    rolling: FloatArray,
    joint: FloatArray,
    dt: float,
    damped: bool,
    quadratic: bool = True,
    n: int = 0,
    kw: int = 0,
) -> tuple[float, float, float, float, float, float]:
    """Energy figures of one step (:class:`passivebot.plant.stepper.StepOutput`), J.

    Returns ``(½ v_f^T A v_f, ½ v+^T A v+, h Q_h . v+, -lambda . W v+, h Σ b phi_dot+²,
    h Σ d (psi_dot+ - theta_dot+)²)``; the last two are 0 without damping. Without
    ``quadratic`` the first two are not computed (0.0): the closed loop only accumulates the
    other four, and the two quadratic forms were a third of this function's work. ``n``, ``kw``:
    the robot and wheel counts, 0 (the default) to read them from ``vp``, ``ws`` and ``joint``
    (as :func:`step_matrices_into`).
    """
    if n == 0:
        N, m, nj = vp.shape[0], ws.shape[0], joint.shape[0]
    else:
        N, m, nj = n + 3, n * kw, n
    e_free = 0.0
    e_post = 0.0
    if quadratic:
        for i in range(N):
            af = 0.0
            ap = 0.0
            for j in range(N):
                af += A[i, j] * v_free[j]
                ap += A[i, j] * vp[j]
            e_free += v_free[i] * af
            e_post += vp[i] * ap
    work = 0.0
    for i in range(N):
        work += dt * Qh[i] * vp[i]
    brake = 0.0
    for i in range(m):
        brake += impulses[i] * ws[i]
    rolling_d = 0.0
    joint_d = 0.0
    if damped:
        acc = 0.0
        for i in range(m):
            acc += rolling[i] * (ws[i] * ws[i])
        rolling_d = dt * acc
        acc = 0.0
        for k in range(nj):
            jr = vp[3 + k] - vp[2]
            acc += joint[k] * (jr * jr)
        joint_d = dt * acc
    return 0.5 * e_free, 0.5 * e_post, work, -brake, rolling_d, joint_d


@jit
def odometry_step(odometry: FloatArray, dphi: FloatArray, body_from_wheels: FloatArray) -> FloatArray:
    """Dead-reckoned poses (n, 3) after encoder increments ``dphi`` (n, k) (``OdometryModel.update``).

    The body displacement ``J_w^+ Δphi`` is applied at the mid-step heading.
    """
    n, kw = dphi.shape
    out = odometry.copy()
    for r in range(n):
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        for w in range(kw):
            d0 += body_from_wheels[r, 0, w] * dphi[r, w]
            d1 += body_from_wheels[r, 1, w] * dphi[r, w]
            d2 += body_from_wheels[r, 2, w] * dphi[r, w]
        mid = odometry[r, 2] + 0.5 * d2
        c, s = math.cos(mid), math.sin(mid)
        out[r, 0] += c * d0 - s * d1
        out[r, 1] += s * d0 + c * d1
        out[r, 2] += d2
    return out
