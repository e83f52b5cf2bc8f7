"""What each robot's own sensors report: wheel encoders, the free-joint encoder, odometry.

Odometry is what a robot can do on its own: integrate the increments of its wheel encoders
through its (assumed) wheel geometry, starting from its true initial pose. Imperfections
(``SensorParams``) are quantisation, white noise and drift; all randomness comes from an
explicit ``np.random.Generator``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import ENABLED as FAST
from passivebot._fast.plant_kernels import odometry_step
from passivebot.plant.params import PlantParams, SensorParams

__all__ = ["OdometryModel", "quantise"]

FloatArray = NDArray[np.float64]


def quantise(angle: FloatArray, counts: int) -> FloatArray:
    """Encoder reading of an angle (rad): whole counts of ``2 pi / counts`` (``counts = 0``: exact)."""
    if counts == 0:
        return angle
    res = 2.0 * math.pi / counts
    return np.asarray(np.floor(angle / res) * res)


class OdometryModel:
    """Dead reckoning of every robot from its own wheel-encoder increments.

    Parameters
    ----------
    params : PlantParams
        Robots' wheel layouts and the sensor imperfections.
    """

    def __init__(self, params: PlantParams) -> None:
        self.sensors: SensorParams = params.sensors
        scale = 1.0 + self.sensors.odometry_radius_error
        # Assumed radius r (1 + e) divides J_w by (1 + e), so J_w^+ is multiplied by it. The
        # robots' own J_w^+ (computed once per robot: the scenario shares one per layout).
        self.body_from_wheels = np.stack([scale * r.robot.body_from_wheels for r in params.robots])  # (n, 3, k)

    def update(
        self,
        odometry: FloatArray,
        angles_before: FloatArray,
        angles_after: FloatArray,
        rng: np.random.Generator | None,
    ) -> FloatArray:
        """Odometry poses (n, 3) after one step, from true wheel angles (n, k) before and after.

        The increment of the encoder readings is mapped to a body displacement
        ``J_w^+ Δphi`` and applied at the mid-step heading (second-order accurate).
        """
        s = self.sensors
        if s.encoder_counts == 0:
            dphi = angles_after - angles_before
        else:
            dphi = quantise(angles_after, s.encoder_counts) - quantise(angles_before, s.encoder_counts)
        if s.odometry_increment_noise > 0.0:
            assert rng is not None
            dphi = dphi + rng.normal(0.0, s.odometry_increment_noise, size=dphi.shape)
        if FAST:  # the same arithmetic, compiled
            return odometry_step(odometry, np.ascontiguousarray(dphi), self.body_from_wheels)
        d = (self.body_from_wheels @ dphi[:, :, None])[:, :, 0]  # body (dx, dy, dpsi)
        mid = odometry[:, 2] + 0.5 * d[:, 2]
        c, sn = np.cos(mid), np.sin(mid)
        out = odometry.copy()
        out[:, 0] += c * d[:, 0] - sn * d[:, 1]
        out[:, 1] += sn * d[:, 0] + c * d[:, 1]
        out[:, 2] += d[:, 2]
        return out

    def read_wheels(
        self, angles: FloatArray, speeds: FloatArray, rng: np.random.Generator | None
    ) -> tuple[FloatArray, FloatArray]:
        """Encoder angle (quantised) and speed (noisy) readings, each (n, k)."""
        s = self.sensors
        a = quantise(angles, s.encoder_counts)
        w = speeds
        if s.wheel_speed_noise > 0.0:
            assert rng is not None
            w = speeds + rng.normal(0.0, s.wheel_speed_noise, size=speeds.shape)
        return a, w

    def read_joints(self, joint_angles: FloatArray, rng: np.random.Generator | None) -> FloatArray:
        """Free-joint encoder readings (n,) of ``psi_k - theta_o`` (rad)."""
        s = self.sensors
        j = quantise(joint_angles, s.joint_encoder_counts)
        if s.joint_angle_noise > 0.0:
            assert rng is not None
            j = j + rng.normal(0.0, s.joint_angle_noise, size=j.shape)
        return j
