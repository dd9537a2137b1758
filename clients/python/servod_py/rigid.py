"""Rigid transforms as 4×4 homogeneous matrices and rotations as rotation vectors, matrices
and quaternions: the conversions the bridge and the trackers share."""

import math

import numpy as np


def matrix_from_column_major(values) -> np.ndarray:
    return np.array(values, dtype=np.float64).reshape(4, 4).T


def rigid_inverse(t: np.ndarray) -> np.ndarray:
    """The inverse of a rigid transform (no LAPACK call in the 1 kHz loop)."""
    out = np.eye(4)
    r = t[:3, :3].T
    out[:3, :3] = r
    out[:3, 3] = -r @ t[:3, 3]
    return out


def rotation_vector_matrix(r) -> np.ndarray:
    """Rodrigues' formula: the rotation of angle ‖r‖ about r/‖r‖."""
    r = np.asarray(r, dtype=np.float64)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * kx @ kx


def transform(rotation_vector, translation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation_vector_matrix(rotation_vector)
    t[:3, 3] = translation
    return t


def quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2.0
    q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return tuple(q)
