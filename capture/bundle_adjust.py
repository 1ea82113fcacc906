"""Bundle adjustment of a camera rig on checkerboard views (capture.calibration step 3).

Parameters: per camera fx, fy, cx, cy, k1, k2, p1, p2 (and k3 unless fixed), its pose
(Rodrigues vector and translation, world -> camera); per board view but the reference
one (which defines the world) the board's pose (board -> world). Residuals: reprojected
minus detected corner, pixels. Solved by Levenberg-Marquardt on the normal equations
with a Jacobian by grouped forward differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix, issparse
from scipy.spatial.transform import Rotation

from .camera import distort


@dataclass
class BundleProblem:
    """The bundle adjustment's observations and parameter layout."""

    n_cams: int
    frames: list[int]        # board frames with a pose parameter (all but the reference)
    ref_frame: int
    cam: np.ndarray          # (n,) camera index of each observation
    pose: np.ndarray         # (n,) board pose index, -1 for the reference frame
    X: np.ndarray            # (n, 3) corner in the board frame
    uv: np.ndarray           # (n, 2) observed pixel
    fix_k3: bool
    n_intr: int = field(init=False)

    def __post_init__(self):
        self.n_intr = 8 if self.fix_k3 else 9

    @property
    def n_cam_params(self) -> int:
        return self.n_intr + 6

    def unpack(self, x: np.ndarray):
        nc = self.n_cam_params
        cams = x[: self.n_cams * nc].reshape(self.n_cams, nc)
        poses = x[self.n_cams * nc:].reshape(-1, 6)
        return cams, poses

    def camera_block(self, K: np.ndarray, dist: np.ndarray, rvec: np.ndarray, t: np.ndarray) -> np.ndarray:
        """One camera's parameters (n_cam_params,): fx fy cx cy, k1 k2 p1 p2 (k3), rvec, t."""
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist[:self.n_intr - 4], rvec, t])

    def intrinsics(self, cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera blocks (n, n_cam_params) -> fx fy cx cy (n, 4) and k1 k2 p1 p2 k3 (n, 5), k3 = 0 if fixed."""
        dist = np.zeros((len(cams), 5))
        dist[:, :self.n_intr - 4] = cams[:, 4:self.n_intr]
        return cams[:, :4], dist

    def residuals(self, x: np.ndarray) -> np.ndarray:
        cams, poses = self.unpack(x)
        Rc = Rotation.from_rotvec(cams[:, self.n_intr:self.n_intr + 3]).as_matrix()
        tc = cams[:, self.n_intr + 3:]
        Rb = np.concatenate([np.eye(3)[None], Rotation.from_rotvec(poses[:, :3]).as_matrix()]) if len(poses) \
            else np.eye(3)[None]
        tb = np.concatenate([np.zeros((1, 3)), poses[:, 3:]])
        pi = self.pose + 1
        Xw = np.einsum("nij,nj->ni", Rb[pi], self.X) + tb[pi]
        Xc = np.einsum("nij,nj->ni", Rc[self.cam], Xw) + tc[self.cam]
        xn = Xc[:, :2] / Xc[:, 2:3]
        focal, dist = self.intrinsics(cams[self.cam])
        uv = distort(xn, dist) * focal[:, 0:2] + focal[:, 2:4]
        return (uv - self.uv).ravel()

    def jacobian(self, x: np.ndarray, step: float = 1e-7) -> csr_matrix:
        """Sparse Jacobian (2n, p) by forward differences, perturbing disjoint columns together.

        A camera's parameter touches only that camera's rows and a board pose's only its
        frame's rows, so parameter j of every camera (and k of every board pose) is
        perturbed in one evaluation: n_intr + 6 + 6 evaluations instead of one per parameter.
        Each row has n_intr + 12 non-zeros of the p columns.
        """
        f0 = self.residuals(x).reshape(-1, 2)
        n = len(self.cam)
        nc = self.n_cam_params
        rows = np.arange(n)
        groups = [(np.arange(self.n_cams) * nc + j, self.cam * nc + j) for j in range(nc)]
        has = self.pose >= 0
        base = self.n_cams * nc
        groups += [(base + 6 * np.arange(len(self.frames)) + k, np.where(has, base + 6 * self.pose + k, -1))
                   for k in range(6)]
        r_idx, c_idx, vals = [], [], []
        for cols, col_of_row in groups:
            h = step * np.maximum(1.0, np.abs(x[cols]))
            xp = x.copy()
            xp[cols] += h
            d = (self.residuals(xp).reshape(-1, 2) - f0)
            ok = col_of_row >= 0
            hh = np.zeros(len(x))
            hh[cols] = h
            c = col_of_row[ok]
            r_idx += [2 * rows[ok], 2 * rows[ok] + 1]
            c_idx += [c, c]
            vals += [d[ok, 0] / hh[c], d[ok, 1] / hh[c]]
        return csr_matrix((np.concatenate(vals), (np.concatenate(r_idx), np.concatenate(c_idx))),
                          shape=(2 * n, len(x)))


def levenberg_marquardt(fun, jac, x0: np.ndarray, max_iter: int = 50, rtol: float = 1e-12) -> np.ndarray:
    """Minimise |fun(x)|^2 by Levenberg-Marquardt on the normal equations (Marquardt's diagonal scaling).

    A few hundred parameters and a good start (Zhang's per-camera solution): J^T J is small
    and well conditioned, and solving it costs a fraction of the SVD or QR of J that
    scipy.optimize.least_squares would take per step (seconds on the shared machine).
    `jac` may return a dense array or a scipy sparse matrix (J^T J is then formed sparse,
    away from multithreaded BLAS, which crawls on an oversubscribed machine).
    """
    x = np.asarray(x0, dtype=float).copy()
    r = fun(x)
    cost = r @ r
    lam = 1e-4
    for _ in range(max_iter):
        J = jac(x)
        H = J.T @ J
        H = H.toarray() if issparse(H) else H
        g = np.asarray(J.T @ r).ravel()
        d = np.diag(H).copy()
        d[d <= 0] = 1.0
        while True:
            try:
                step = np.linalg.solve(H + lam * np.diag(d), -g)
            except np.linalg.LinAlgError:  # singular at this damping: damp more, within the same bound
                step = None
            if step is not None:
                r_new = fun(x + step)
                cost_new = r_new @ r_new
                if np.isfinite(cost_new) and cost_new <= cost:
                    break
            lam *= 10
            if lam > 1e12:
                return x
        x, r = x + step, r_new
        done = cost - cost_new <= rtol * cost
        cost = cost_new
        lam = max(lam / 10, 1e-12)
        if done:
            break
    return x
