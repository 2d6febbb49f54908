"""Rotations on SO(3) with plain floats: the exponential map and the few products the laws need.

A rotation `R_world_body` is a row-major 9-tuple and a vector a 3-tuple; quaternions appear only
at the edges (`quat_wxyz`). G_MPS2 is the one gravity of the vehicle and the controller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.vec import Vec3

Mat3 = tuple[float, float, float, float, float, float, float, float, float]

G_MPS2 = 9.81  # standard gravity used throughout (plant and controller), m/s^2
IDENTITY: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def as_vec3(a: Sequence[float] | np.ndarray) -> Vec3:
    """Any 3-sequence (tuple, list, numpy array) as a tuple of Python floats."""
    x, y, z = (float(c) for c in a)
    return (x, y, z)


def as_mat3(R: Sequence[float] | np.ndarray) -> Mat3:
    """A (3, 3) array or a row-major 9-sequence as a row-major 9-tuple of floats."""
    flat: list[float] = np.asarray(R, dtype=float).reshape(9).tolist()
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = flat
    return (r00, r01, r02, r10, r11, r12, r20, r21, r22)


def to_array(R: Mat3) -> np.ndarray:
    """Row-major 9-tuple to a (3, 3) numpy array."""
    return np.array(R, dtype=float).reshape(3, 3)


def expm_so3(wx: float, wy: float, wz: float) -> Mat3:
    """exp(S(phi)) for the rotation vector phi = (wx, wy, wz), rad (Rodrigues' formula)."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-12:
        # Taylor to second order: exact to rounding for such small angles.
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    return (
        1.0 - b * (wy * wy + wz * wz),
        -a * wz + b * wx * wy,
        a * wy + b * wx * wz,
        a * wz + b * wx * wy,
        1.0 - b * (wx * wx + wz * wz),
        -a * wx + b * wy * wz,
        -a * wy + b * wx * wz,
        a * wx + b * wy * wz,
        1.0 - b * (wx * wx + wy * wy),
    )


def matmul(A: Mat3, B: Mat3) -> Mat3:
    """A @ B for row-major 9-tuples."""
    a11, a12, a13, a21, a22, a23, a31, a32, a33 = A
    b11, b12, b13, b21, b22, b23, b31, b32, b33 = B
    return (
        a11 * b11 + a12 * b21 + a13 * b31,
        a11 * b12 + a12 * b22 + a13 * b32,
        a11 * b13 + a12 * b23 + a13 * b33,
        a21 * b11 + a22 * b21 + a23 * b31,
        a21 * b12 + a22 * b22 + a23 * b32,
        a21 * b13 + a22 * b23 + a23 * b33,
        a31 * b11 + a32 * b21 + a33 * b31,
        a31 * b12 + a32 * b22 + a33 * b32,
        a31 * b13 + a32 * b23 + a33 * b33,
    )


def rotate(R: Mat3, v: Sequence[float]) -> Vec3:
    """R v."""
    x, y, z = v
    return (
        R[0] * x + R[1] * y + R[2] * z,
        R[3] * x + R[4] * y + R[5] * z,
        R[6] * x + R[7] * y + R[8] * z,
    )


def rotate_transpose(R: Mat3, v: Sequence[float]) -> Vec3:
    """R^T v."""
    x, y, z = v
    return (
        R[0] * x + R[3] * y + R[6] * z,
        R[1] * x + R[4] * y + R[7] * z,
        R[2] * x + R[5] * y + R[8] * z,
    )


def euler_zyx(R: Mat3) -> Vec3:
    """(roll phi, pitch theta, yaw psi), rad, of R = Rz(psi) Ry(theta) Rx(phi)."""
    pitch = -math.asin(max(-1.0, min(1.0, R[6])))
    return (math.atan2(R[7], R[8]), pitch, math.atan2(R[3], R[0]))


def from_euler_zyx(roll: float, pitch: float, yaw: float) -> Mat3:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def quat_wxyz(R: Mat3) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of R, for viser (which wants wxyz), w >= 0."""
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = R
    tr = r11 + r22 + r33
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s)
    elif r11 > r22 and r11 > r33:
        s = 2.0 * math.sqrt(1.0 + r11 - r22 - r33)
        q = ((r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s)
    elif r22 > r33:
        s = 2.0 * math.sqrt(1.0 + r22 - r11 - r33)
        q = ((r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r33 - r11 - r22)
        q = ((r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
