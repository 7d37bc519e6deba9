"""SE(3) log and its right Jacobian inverse (mink's ``se3_rminus`` / ``se3_jlog``) for many
poses at once, in numpy.

The IK's frame tasks need, for every tracked frame of every stroke solved together, the
error log(T_target^-1 T_frame) and jlog of it. mink computes them one pose per call
(compiled); solving a batch of strokes in lockstep calls for all of them in one pass,
where a call per pose would cost more than the whole batch. The formulas are mink's
(mink/lie/_lie_ops_c.c, Sola et al.): the same branches for small angles, the same
tangent order (translation, then rotation). tests/test_mocap_ik_batch.py checks them
against mink's SE3 at random, near-identity and near-half-turn poses.
"""
from __future__ import annotations

import numpy as np

EPS = 1e-10   # mink's threshold between the closed forms and their series


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors -> (..., 3, 3) cross-product matrices."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _hamilton() -> np.ndarray:
    """(4, 16): the Hamilton product as a linear map of the outer product a b^T (wxyz)."""
    table = np.zeros((4, 4, 4))
    sign = {(0, 0): (0, 1), (0, 1): (1, 1), (0, 2): (2, 1), (0, 3): (3, 1), (1, 0): (1, 1), (1, 1): (0, -1),
            (1, 2): (3, 1), (1, 3): (2, -1), (2, 0): (2, 1), (2, 1): (3, -1), (2, 2): (0, -1), (2, 3): (1, 1),
            (3, 0): (3, 1), (3, 1): (2, 1), (3, 2): (1, -1), (3, 3): (0, -1)}
    for (j, k), (i, s) in sign.items():   # e_j e_k = s e_i for the basis 1, i, j, k
        table[i, j, k] = s
    return table.reshape(4, 16)


_HAMILTON_T = _hamilton().T


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) wxyz quaternions (broadcasting)."""
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(*outer.shape[:-2], 16) @ _HAMILTON_T


def conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def log_and_jlog(quat: np.ndarray, trans: np.ndarray):
    """For poses X = (quat wxyz (..., 4), translation (..., 3)): the tangent xi = log(X)
    (..., 6: translation part rho, rotation part omega) and the blocks of jlog(X) =
    rjacinv(xi) = [[L, -M], [0, L]] as L (..., 3, 3) and M (..., 3, 3) (M = L Q L; L = I,
    M = 0 where the rotation angle is below mink's threshold, as mink returns the identity
    there).

    mink forms Q(-rho, -omega) from products of cross-product matrices; with [a]x[b]x =
    b a^T - (a.b) I and [w]x[v]x[w]x = -(v.w)[w]x those reduce to outer products:
    Q = -(1/2 + C t2)[rho]x + (B + 2C)(rho.omega)[omega]x + B(rho omega^T + omega rho^T)
        - 2D(rho.omega) omega omega^T + 2(rho.omega)(D t2 - B) I,  t2 = |omega|^2."""
    # so3 log with w >= 0: angle in [0, pi]
    q = np.where(quat[..., :1] < 0.0, -quat, quat)
    vec = q[..., 1:]
    norm = np.sqrt(np.einsum("...i,...i->...", vec, vec))
    tiny = norm < EPS
    angle = 2.0 * np.arctan2(norm, q[..., 0])
    omega = vec * np.where(tiny, 0.0, angle / np.where(tiny, 1.0, norm))[..., None]
    t2 = np.einsum("...i,...i->...", omega, omega)
    small = t2 < EPS
    th = np.where(small, 1.0, np.sqrt(t2))                 # a safe angle for the closed forms
    w_hat = skew(omega)
    outer = omega[..., :, None] * omega[..., None, :]
    eye = np.eye(3)
    # rho = Vinv t, Vinv = I - [omega]x / 2 + coeff [omega]x^2, [omega]x^2 = omega omega^T - t2 I
    half = 0.5 * th
    coeff = np.where(small, 1.0 / 12.0, (1.0 - 0.5 * th * np.cos(half) / np.sin(half)) / (th * th))
    dot = np.einsum("...i,...i->...", omega, trans)
    rho = (trans - 0.5 * np.einsum("...ij,...j->...i", w_hat, trans)
           + coeff[..., None] * (omega * dot[..., None] - t2[..., None] * trans))
    xi = np.concatenate([rho, omega], axis=-1)

    # jlog = ljacinv(-xi): so3 ljacinv of -omega and Q(-rho, -omega)
    sin, cos = np.sin(th), np.cos(th)
    t2s = th * th
    beta = (1.0 - th * sin / (2.0 * (1.0 - cos))) / t2s
    lji = eye + beta[..., None, None] * (outer - t2s[..., None, None] * eye) + 0.5 * w_hat
    t4 = t2s * t2s
    B = (th - sin) / (t2s * th)
    C = (1.0 - 0.5 * t2s - cos) / t4
    D = (2.0 * th - 3.0 * sin + th * cos) / (2.0 * t4 * th)
    rw = np.einsum("...i,...i->...", rho, omega)
    cross_terms = rho[..., :, None] * omega[..., None, :]
    Q = ((-(0.5 + C * t2s))[..., None, None] * skew(rho) + ((B + 2.0 * C) * rw)[..., None, None] * w_hat
         + B[..., None, None] * (cross_terms + np.swapaxes(cross_terms, -1, -2))
         - (2.0 * D * rw)[..., None, None] * outer + (2.0 * rw * (D * t2s - B))[..., None, None] * eye)
    M = lji @ Q @ lji
    lji = np.where(small[..., None, None], eye, lji)
    M = np.where(small[..., None, None], 0.0, M)
    return xi, lji, M
