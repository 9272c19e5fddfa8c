"""Rigid motions of the rig's nodes as glTF wants them: pivots and unit quaternions.

glTF animates a node by translation and rotation (a quaternion ``(x, y, z, w)``); the rig gives
4x4 matrices. These convert between the two and find the pivot a rotation turns about.
"""

from __future__ import annotations

import numpy as np


def fixed_point(T, near) -> np.ndarray:
    """The point of a rigid motion's axis nearest ``near`` (the pivot of a rotation).

    Solves ``(I − R) p = t`` in the least-squares sense with a small pull towards ``near``,
    which picks the point of the rotation axis closest to ``near``.
    """
    T = np.asarray(T, float)
    R, t = T[:3, :3], T[:3, 3]
    A = np.eye(3) - R
    lam = 1e-6
    lhs = A.T @ A + lam * np.eye(3)
    rhs = A.T @ t + lam * np.asarray(near, float)
    return np.linalg.solve(lhs, rhs)


def quats_from_matrices(Rs) -> np.ndarray:
    """Unit quaternions (K, 4) (x, y, z, w) of K rotation matrices.

    Exact identities skip the SVD and give (0, 0, 0, 1).
    """
    Rs = np.asarray(Rs, float).reshape(-1, 3, 3)
    out = np.zeros((len(Rs), 4))
    out[:, 3] = 1.0
    todo = np.flatnonzero(~(Rs == np.eye(3)).all(axis=(1, 2)))
    if not len(todo):
        return out
    # Project to the nearest rotation first: a blended matrix may be slightly off.
    U, _, Vt = np.linalg.svd(Rs[todo])
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        R[flip] = U[flip] @ np.diag([1.0, 1.0, -1.0]) @ Vt[flip]
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    w = np.sqrt(np.maximum(0.0, 1 + d0 + d1 + d2)) / 2
    x = np.sqrt(np.maximum(0.0, 1 + d0 - d1 - d2)) / 2
    y = np.sqrt(np.maximum(0.0, 1 - d0 + d1 - d2)) / 2
    z = np.sqrt(np.maximum(0.0, 1 - d0 - d1 + d2)) / 2
    x = np.copysign(x, R[:, 2, 1] - R[:, 1, 2])
    y = np.copysign(y, R[:, 0, 2] - R[:, 2, 0])
    z = np.copysign(z, R[:, 1, 0] - R[:, 0, 1])
    q = np.stack([x, y, z, w], axis=1)
    out[todo] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def quat_from_matrix(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (glTF order)."""
    return quats_from_matrices(R)[0]


def quat_to_matrix(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w) (glTF order)."""
    x, y, z, w = np.asarray(q, float)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])