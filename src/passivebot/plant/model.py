"""The multibody model: object + n robots on free joints, in reduced coordinates.

Coordinates ``q = (x_o, y_o, theta_o, psi_1 ... psi_n)``, shape (N,) with ``N = n + 3``: the
object's centre of mass and heading, and each robot's absolute yaw. Robot ``k``'s centre is
``p_k = p_o + R(theta_o) s_k``; its body velocity is ``nu_k = (R(psi_k)^T p_dot_k, psi_dot_k)``,
linear in ``q_dot``: ``nu_k = B_k(q) q_dot`` with ``B_k`` of shape (3, N). Its wheels turn at
``phi_dot_k = J_w,k nu_k``, so the wheel-speed map is ``W(q) = [J_w,k B_k(q)]_k`` of shape
(n k, N).

Kinetic energy: ``T = ½ m_o |p_dot_o|² + ½ I_o theta_dot² + Σ_k ½ nu_k^T M_b,k nu_k`` with the
robot's body-frame inertia ``M_b,k = diag(m, m, I) + I_w J_w^T J_w`` (wheel spin included).
Hence ``M(q) = diag(m_o, m_o, I_o, 0...) + Σ_k B_k^T M_b,k B_k``. The velocity-product terms
follow from each robot's Euler–Poincaré equation on SE(2),
``M_b nu_dot + C(nu) = F`` with ``C(nu) = (-omega p_y, omega p_x, v_x p_y - v_y p_x)`` and
``p = (M_b nu)_xy``, projected through ``B_k``: ``c(q, q_dot) = Σ_k B_k^T (M_b,k B_dot_k q_dot +
C(nu_k))``. Equations of motion: ``M(q) q_ddot + c(q, q_dot) = Q``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.plant.params import PlantParams

__all__ = ["Assembly", "PlantModel"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Assembly:
    """The model's matrices at one configuration, computed together (they share ``B``).

    Attributes
    ----------
    body_jacobian : ndarray, shape (n, 3, N)
        ``B_k(q)``: body velocity of robot k from ``q_dot``.
    mass_matrix : ndarray, shape (N, N)
        ``M(q)``, kg / kg m² / kg m.
    wheel_map : ndarray, shape (n k, N)
        ``W(q)``: all wheel speeds (rad/s), robot-major, from ``q_dot``.
    velocity_terms : ndarray, shape (N,)
        ``c(q, q_dot)``, generalized forces (N, N m).
    """

    body_jacobian: FloatArray
    mass_matrix: FloatArray
    wheel_map: FloatArray
    velocity_terms: FloatArray


class PlantModel:
    """Mass matrix, velocity-product terms, wheel map and generalized forces of the plant.

    This is the full multibody form of the paper's eq. 7 (``M q_ddot + D q_dot = F_h + F_w`` per
    robot with its share of the object): the object, every robot's yaw about its free joint and
    the wheels in one mass matrix, instead of the per-robot 2-D model the controllers are designed
    on (:func:`passivebot.control.apparent.robot_acceleration`).

    Parameters
    ----------
    params : PlantParams
        Validated plant parameters; the model keeps stacked copies of the per-robot data.
    """

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self.n = params.n_robots
        self.k = params.n_wheels
        self.N = params.n_dof
        self.s = np.asarray(params.attachments, dtype=float)  # (n, 2) object frame
        self.handles = np.asarray(params.handles, dtype=float)  # (H, 2) object frame
        self.body_inertia = np.stack([r.body_inertia for r in params.robots])  # (n, 3, 3)
        self.wheel_jacobians = np.stack([r.robot.wheel_jacobian for r in params.robots])  # (n, k, 3)
        self.rolling = np.repeat([r.rolling_resistance for r in params.robots], self.k)  # (n k,)
        self.joint = np.array([r.joint_friction for r in params.robots])  # (n,)
        self.object_mass = params.object.mass
        self.object_inertia = params.object.yaw_inertia
        # J s_k (s_k turned by +90°): d/dtheta of R(theta) s_k is R(theta) J s_k.
        self._js = np.stack([-self.s[:, 1], self.s[:, 0]], axis=1)
        self._rows = np.arange(self.n)
        # Joint-friction damping matrix: sum_k d_k g_k g_k^T with g_k = e_{3+k} - e_theta.
        g = np.zeros((self.n, self.N))
        g[:, 2] = -1.0
        g[self._rows, 3 + self._rows] = 1.0
        self._joint_rate = g  # (n, N): psi_dot_k - theta_dot
        self.joint_damping = (g.T * self.joint) @ g
        B0 = np.zeros((self.n, 3, self.N))
        B0[self._rows, 2, 3 + self._rows] = 1.0
        self._B_template = B0
        ravel = np.ravel_multi_index
        shape = B0.shape
        self._B_index = np.concatenate(
            [
                ravel((self._rows, np.full(self.n, i), np.full(self.n, j)), shape)
                for i, j in ((0, 0), (0, 1), (1, 0), (1, 1), (0, 2), (1, 2))
            ]
        )
        self.has_damping = bool(np.any(self.rolling > 0) or np.any(self.joint > 0))
        dm = np.zeros(self.N)
        dm[:3] = (self.object_mass, self.object_mass, self.object_inertia)
        self._object_mass_diag = dm

    # ------------------------------------------------------------------ kinematics
    def body_jacobian(self, q: ArrayLike) -> FloatArray:
        """``B_k(q)``, shape (n, 3, N): ``nu_k = B_k q_dot`` (robot body velocity, body frame).

        Parameters
        ----------
        q : array-like, shape (N,)
            Configuration (m, m, rad, rad...).
        """
        q = np.asarray(q, dtype=float)
        # One cos/sin call for psi_k and beta_k = theta - psi_k (object heading seen from robot k).
        ang = np.concatenate([q[3:], q[2] - q[3:]])
        c, s = np.cos(ang), np.sin(ang)
        n = self.n
        cp, sp, cb, sb = c[:n], s[:n], c[n:], s[n:]
        jx, jy = self._js[:, 0], self._js[:, 1]
        B = self._B_template.copy()
        # Rows R(psi)^T on p_dot_o; column theta: R(psi)^T R(theta) J s = R(theta - psi) J s.
        B.reshape(-1)[self._B_index] = np.concatenate([cp, sp, -sp, cp, cb * jx - sb * jy, sb * jx + cb * jy])
        return B

    def wheel_speed_map(self, q: ArrayLike) -> FloatArray:
        """``W(q)``, shape (n k, N): wheel speeds ``phi_dot = W q_dot`` (rad/s), robot-major."""
        return self._wheel_map(self.body_jacobian(q))

    def _wheel_map(self, B: FloatArray) -> FloatArray:
        return np.asarray((self.wheel_jacobians @ B).reshape(self.n * self.k, self.N))

    def robot_poses(self, q: ArrayLike) -> FloatArray:
        """World poses ``(x, y, psi)`` of the robot centres, shape (n, 3)."""
        q = np.asarray(q, dtype=float)
        c, s = np.cos(q[2]), np.sin(q[2])
        x = q[0] + c * self.s[:, 0] - s * self.s[:, 1]
        y = q[1] + s * self.s[:, 0] + c * self.s[:, 1]
        return np.stack([x, y, q[3:]], axis=1)

    def robot_velocities(self, q: ArrayLike, v: ArrayLike) -> FloatArray:
        """World velocities ``(x_dot, y_dot, psi_dot)`` of the robot centres, shape (n, 3)."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        c, s = np.cos(q[2]), np.sin(q[2])
        ex = c * self.s[:, 0] - s * self.s[:, 1]
        ey = s * self.s[:, 0] + c * self.s[:, 1]
        return np.stack([v[0] - v[2] * ey, v[1] + v[2] * ex, v[3:]], axis=1)

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: ArrayLike) -> FloatArray:
        """``M(q)``, shape (N, N), symmetric positive definite: ``T = ½ q_dot^T M q_dot``."""
        return self._mass_matrix(self.body_jacobian(q))

    def _mass_matrix(self, B: FloatArray) -> FloatArray:
        MB = (self.body_inertia @ B).reshape(3 * self.n, self.N)
        M = B.reshape(3 * self.n, self.N).T @ MB
        M[np.diag_indices(self.N)] += self._object_mass_diag
        return np.asarray(M)

    def velocity_product_terms(self, q: ArrayLike, v: ArrayLike) -> FloatArray:
        """Centripetal and gyroscopic terms ``c(q, q_dot)``, shape (N,).

        ``c = Σ_k B_k^T (M_b,k B_dot_k q_dot + C(nu_k))`` (module docstring); it satisfies
        ``q_dot . c = ½ q_dot^T M_dot q_dot``, so ``M q_ddot + c = Q`` conserves energy when
        ``Q = 0``.
        """
        q = np.asarray(q, dtype=float)
        return self._velocity_terms(self.body_jacobian(q), q, np.asarray(v, dtype=float))

    def _velocity_terms(self, B: FloatArray, q: FloatArray, v: FloatArray) -> FloatArray:
        nu = B @ v  # (n, 3)
        theta_dot, psi_dot = v[2], v[3:]
        # B_dot q_dot: top rows J(-psi_dot nu_xy + theta_dot² R(theta - psi) J s), bottom row 0.
        a = theta_dot**2 * B[:, :2, 2] - psi_dot[:, None] * nu[:, :2]
        X = np.zeros((self.n, 3, 2))
        X[:, :, 0] = nu
        X[:, 0, 1], X[:, 1, 1] = -a[:, 1], a[:, 0]
        Y = self.body_inertia @ X  # columns: body momenta (p_x, p_y, h) and M_b B_dot q_dot
        p = Y[:, :, 0]
        g = Y[:, :, 1]
        g[:, 0] -= psi_dot * p[:, 1]
        g[:, 1] += psi_dot * p[:, 0]
        g[:, 2] += nu[:, 0] * p[:, 1] - nu[:, 1] * p[:, 0]
        return np.asarray(B.reshape(3 * self.n, self.N).T @ g.reshape(-1))

    def assemble(self, q: ArrayLike, v: ArrayLike) -> Assembly:
        """``B``, ``M``, ``W`` and ``c`` at ``(q, q_dot)`` in one pass (what a step needs)."""
        q = np.asarray(q, dtype=float)
        B = self.body_jacobian(q)
        return Assembly(
            body_jacobian=B,
            mass_matrix=self._mass_matrix(B),
            wheel_map=self._wheel_map(B),
            velocity_terms=self._velocity_terms(B, q, np.asarray(v, dtype=float)),
        )

    def kinetic_energy(self, q: ArrayLike, v: ArrayLike) -> float:
        """``T = ½ q_dot^T M(q) q_dot``, J."""
        v = np.asarray(v, dtype=float)
        return float(0.5 * v @ self.mass_matrix(q) @ v)

    def momentum(self, q: ArrayLike, v: ArrayLike) -> tuple[FloatArray, float]:
        """Total linear momentum (2,) (kg m/s) and angular momentum about the world origin (kg m²/s).

        By Noether's theorem they are ``∂T/∂q_dot`` along the symmetry directions: a
        translation of everything, ``(1, 0, 0...)`` / ``(0, 1, 0...)``, and a rotation of
        everything about the origin, ``(-y_o, x_o, 1, 1 ... 1)``.
        """
        q = np.asarray(q, dtype=float)
        p = self.mass_matrix(q) @ np.asarray(v, dtype=float)
        rot = np.ones(self.N)
        rot[0], rot[1] = -q[1], q[0]
        return p[:2].copy(), float(rot @ p)

    # ------------------------------------------------------------------ generalized forces
    def human_generalized_force(self, q: ArrayLike, forces: ArrayLike) -> FloatArray:
        """Generalized force ``Q_h`` (N,) of world forces (H, 2) (N) at the handle points.

        A force ``f`` at ``r = R(theta_o) h`` from the centre of mass does virtual work
        ``f . (dp_o + dtheta J r)``: force ``f`` on ``p_o``, moment ``cross2(r, f)`` on ``theta_o``.
        """
        q = np.asarray(q, dtype=float)
        f = np.asarray(forces, dtype=float)
        c, s = np.cos(q[2]), np.sin(q[2])
        rx = c * self.handles[:, 0] - s * self.handles[:, 1]
        ry = s * self.handles[:, 0] + c * self.handles[:, 1]
        Q = np.zeros(self.N)
        Q[:2] = f.sum(axis=0)
        Q[2] = rx @ f[:, 1] - ry @ f[:, 0]
        return Q

    def damping_matrix(self, W: FloatArray) -> FloatArray:
        """``D = W^T diag(b) W + Σ_k d_k g_k g_k^T`` (N, N): rolling and joint viscous losses.

        Parameters
        ----------
        W : ndarray, shape (n k, N)
            Wheel-speed map at the current configuration.
        """
        return np.asarray((W.T * self.rolling) @ W + self.joint_damping)

    def rolling_resistance_force(self, q: ArrayLike, v: ArrayLike) -> FloatArray:
        """Generalized force (N,) of the wheel torques ``-b phi_dot``: ``-W^T diag(b) W q_dot``."""
        W = self.wheel_speed_map(q)
        return np.asarray(-W.T @ (self.rolling * (W @ np.asarray(v, dtype=float))))

    def joint_friction_force(self, v: ArrayLike) -> FloatArray:
        """Generalized force (N,) of the free-joint torques ``-d_k (psi_dot_k - theta_dot)``."""
        return np.asarray(-self.joint_damping @ np.asarray(v, dtype=float))

    def joint_rates(self, v: ArrayLike) -> FloatArray:
        """Free-joint rates ``psi_dot_k - theta_dot``, shape (n,), rad/s."""
        return np.asarray(self._joint_rate @ np.asarray(v, dtype=float))

    def brake_generalized_force(self, q: ArrayLike, torques: ArrayLike) -> FloatArray:
        """Generalized force (N,) of signed wheel torques (n, k): ``W^T tau``.

        Per robot this is the braking wrench ``J_w^T tau`` of eq. 2 mapped through ``B_k^T``.
        """
        W = self.wheel_speed_map(q)
        return np.asarray(W.T @ np.asarray(torques, dtype=float).reshape(-1))
