"""Batched Levenberg–Marquardt pose refinement (what :func:`singleshot6d.geometry.solve_pnp_batch` runs
after its initial solutions) and the rotation-vector exponential map it steps with. Numpy only.

Units: metres for 3D points and translations, pixels for image points, radians for rotation vectors.
"""
from __future__ import annotations

import numpy as np


@np.errstate(divide="ignore", invalid="ignore", over="ignore")  # non-finite states are never accepted
def refine_pose_lm(
    object_points: np.ndarray,
    image_points: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    max_iterations: int = 20,
    rtol: float = 1e-10,
    xtol: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg–Marquardt refinement of n poses at once, each minimising its sum of squared
    reprojection errors (px²) — what OpenCV's ``solvePnPRefineLM`` does one problem at a time.

    ``object_points`` (n,N,3) m, ``image_points`` (n,N,2) px, ``K`` (n,3,3), initial ``R`` (n,3,3) and
    ``t`` (n,3) m. Per problem: Gauss–Newton steps damped by Marquardt's λ·diag(JᵀJ) (λ from 1e-6,
    ÷10 after a step that lowers the error, ×10 and the step undone otherwise), the rotation updated
    on the left by the exponential map of a rotation vector; a problem stops after an accepted step
    below ``xtol`` (rad for the rotation, relative to the initial ‖t‖∞ for the translation; each step
    shrank ~100× on the test problems, so the distance left is far below ``xtol``), when a step changes
    its error by less than ``rtol`` relative (either way: rounding), when λ exceeds 1e8 or after
    ``max_iterations``. All problems
    advance together in batched numpy (no Python loop over problems). Returns refined (R, t); a
    problem's error never increases (non-finite problems come back unchanged).
    """
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    n, N = obj.shape[:2]
    pose = np.concatenate([np.reshape(R, (n, 9)), np.reshape(t, (n, 3))], 1).astype(np.float64)  # (n,12)
    state, cost = _reprojection(obj, img, K, pose)
    lam = np.full(n, 1e-6)
    done = ~np.isfinite(cost)
    # step sizes in rad for the rotation and relative to the initial ‖t‖∞ for the translation
    step_scale = np.concatenate([np.ones((n, 3)), np.repeat(np.abs(pose[:, 9:]).max(1, keepdims=True), 3, 1)], 1)
    for _ in range(max_iterations):
        if done.all():
            break
        q, uvw, e = state[..., 0:3], state[..., 3:6], state[..., 6:8]
        # d(u,v)/d(camera point) (n,N,2,3); the rotation columns are those times −[q]× (δ × q = −[q]×δ)
        duv = (K[:, None, :2, :] - (e + img)[..., None] * K[:, None, None, 2, :]) / uvw[..., 2:, None]
        J = np.concatenate([duv @ _skew(-q), duv], -1).reshape(n, 2 * N, 6)
        Jt = np.swapaxes(J, 1, 2)
        A = Jt @ J
        A[done] = np.eye(6)  # (finished problems: any regular system)
        np.einsum("nii->ni", A)[...] *= 1.0 + lam[:, None]  # Marquardt: λ·diag(JᵀJ)
        step = -np.linalg.solve(A, Jt @ e.reshape(n, 2 * N, 1))[..., 0]
        R_new = rotation_from_vectors(step[:, :3]) @ pose[:, :9].reshape(n, 3, 3)
        pose_new = np.concatenate([R_new.reshape(n, 9), pose[:, 9:] + step[:, 3:]], 1)
        state_new, cost_new = _reprojection(obj, img, K, pose_new)
        better = (cost_new < cost) & ~done
        small = np.abs(step / step_scale).max(1) < xtol
        done |= (better & small) | (np.abs(cost_new - cost) <= rtol * cost)
        pose = np.where(better[:, None], pose_new, pose)
        state = np.where(better[:, None, None], state_new, state)
        cost = np.where(better, cost_new, cost)
        lam *= np.where(better, 0.1, 10.0)
        done |= lam > 1e8
    return pose[:, :9].reshape(n, 3, 3), pose[:, 9:]


def _reprojection(obj: np.ndarray, img: np.ndarray, K: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For :func:`refine_pose_lm`: per point (n,N,8) the rotated model point q = R·X, the homogeneous
    pixel K·(q + t) and the error against ``img`` (px), and per problem (n,) the squared error — inf
    where not finite. ``pose`` (n,12): R row-major, then t."""
    out = np.empty(obj.shape[:2] + (8,))
    q, uvw, e = out[..., 0:3], out[..., 3:6], out[..., 6:8]
    np.matmul(obj, np.swapaxes(pose[:, :9].reshape(-1, 3, 3), -1, -2), out=q)
    np.matmul(q + pose[:, None, 9:], np.swapaxes(K, -1, -2), out=uvw)
    np.subtract(uvw[..., :2] / uvw[..., 2:], img, out=e)
    cost = np.einsum("nij,nij->n", e, e)
    return out, np.where(np.isfinite(cost), cost, np.inf)


_SKEW_AT = np.array([1, 2, 3, 5, 6, 7])  # the flat (3,3) entries of [w]×, from w[_SKEW_FROM] × _SKEW_SIGN
_SKEW_FROM = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def _skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrices [w]× (…,3,3) of vectors (…,3): [w]× v = w × v."""
    out = np.zeros(w.shape[:-1] + (9,))
    out[..., _SKEW_AT] = w[..., _SKEW_FROM] * _SKEW_SIGN
    return out.reshape(w.shape[:-1] + (3, 3))


def rotation_from_vectors(w: np.ndarray) -> np.ndarray:
    """Rotations (n,3,3) of rotation vectors ``w`` (n,3) (axis × angle in rad; Rodrigues' formula)."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.sqrt((w * w).sum(-1))
    k = w / np.where(theta > 0, theta, 1.0)[:, None]
    c, s = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    return c * np.eye(3) + s * _skew(k) + (1.0 - c) * (k[:, :, None] * k[:, None, :])
