"""The sphere of known radius whose image fits a silhouette: a cone through unit rays.

The rays e_i (n, 3) through a sphere's silhouette form a cone around the origin: with axis a and
half angle theta, e_i . a = cos theta. The sphere of radius R tangent to that cone has its centre
at c = a R / sin(theta). Silhouettes are cut by occluders (the plate edge) and the image border,
so the cone is found by consensus of ray triplets first, then by linear least squares on the
agreeing rays, trimmed of rays that do not fit. The kernels are compiled: they run on every frame
and each is a few loops over a few dozen rays.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

from ballbal._numba import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=True)
def _cone_score(x, y, z, ax, ay, az, outer, inner):
    """Support of a cone hypothesis by rays (x, y, z each (n,)): -2 per ray outside the
    cone's band (cosine to the axis below ``outer``), +1 per ray on it, 0 inside."""
    score = 0
    for i in range(x.shape[0]):
        cosine = x[i] * ax + y[i] * ay + z[i] * az
        score += 3 * (cosine >= outer) - 2 - (cosine >= inner)
    return score


@numba.njit(cache=True, nogil=True)
def _consensus_kernel(rays, triplets, tol_rad, inliers):
    """Best hypothesis of :func:`consensus_cone`: fills ``inliers`` (n,), returns axis, half.

    The tips of unit rays on a cone around the origin lie on a circle: the normal of the plane
    through three tips is the axis, its distance from the origin the cosine of the half angle.
    The band of a hypothesis is half +- tol_rad, its bounds' cosines by the angle-sum formulas.
    """
    x, y, z = rays[:, 0].copy(), rays[:, 1].copy(), rays[:, 2].copy()
    cos_tol, sin_tol = np.cos(tol_rad), np.sin(tol_rad)
    best_score, best = -(10**9), np.zeros(6)  # axis x, y, z, cos half, outer, inner
    for t in range(triplets.shape[0]):
        i0, i1, i2 = triplets[t, 0], triplets[t, 1], triplets[t, 2]
        px, py, pz = x[i1] - x[i0], y[i1] - y[i0], z[i1] - z[i0]
        qx, qy, qz = x[i2] - x[i0], y[i2] - y[i0], z[i2] - z[i0]
        ax, ay, az = py * qz - pz * qy, pz * qx - px * qz, px * qy - py * qx
        norm = max(np.sqrt(ax * ax + ay * ay + az * az), 1e-12)
        ax, ay, az = ax / norm, ay / norm, az / norm
        cos_half = ax * x[i0] + ay * y[i0] + az * z[i0]
        if cos_half < 0:
            ax, ay, az, cos_half = -ax, -ay, -az, -cos_half
        cos_half = min(cos_half, 1.0)
        sin_half = np.sqrt(1.0 - cos_half * cos_half)
        outer = cos_half * cos_tol - sin_half * sin_tol  # cos(half + tol)
        inner = cos_half * cos_tol + sin_half * sin_tol if sin_half > sin_tol else 1.0
        score = _cone_score(x, y, z, ax, ay, az, outer, inner)
        if score > best_score:
            best_score = score
            best[0], best[1], best[2], best[3], best[4], best[5] = ax, ay, az, cos_half, outer, inner
    for i in range(x.shape[0]):
        cosine = x[i] * best[0] + y[i] * best[1] + z[i] * best[2]
        inliers[i] = best[4] <= cosine < best[5]
    best[3] = np.arccos(best[3])
    return best[:4]


@numba.njit(cache=True, nogil=True)
def _fit_cone_kernel(rays, keep):
    """Least-squares cone (axis x, y, z, half angle) through ``rays[keep]``; half < 0 when
    the normal equations are singular. See :func:`fit_cone`."""
    m00 = m01 = m02 = m11 = m12 = m22 = b0 = b1 = b2 = 0.0
    for i in range(rays.shape[0]):
        if keep[i]:
            x, y, z = rays[i, 0], rays[i, 1], rays[i, 2]
            m00 += x * x
            m01 += x * y
            m02 += x * z
            m11 += y * y
            m12 += y * z
            m22 += z * z
            b0 += x
            b1 += y
            b2 += z
    # the symmetric 3 x 3 system by its cofactors
    c00, c01, c02 = m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11
    c11, c12, c22 = m00 * m22 - m02 * m02, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    out = np.zeros(4)
    if not abs(det) > 1e-300:
        out[3] = -1.0
        return out
    w0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
    w1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
    w2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
    norm = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    out[0], out[1], out[2] = w0 / norm, w1 / norm, w2 / norm
    out[3] = np.arccos(min(1.0 / norm, 1.0))
    return out


@numba.njit(cache=True, nogil=True)
def _cone_residuals_kernel(c, rays, radius_m, keep, res, jac):
    """Fills ``res`` (k,), ``jac`` (k, 3) of :func:`cone_residuals` at the rays kept."""
    k = 0
    for i in range(rays.shape[0]):
        if keep[i]:
            dot = rays[i, 0] * c[0] + rays[i, 1] * c[1] + rays[i, 2] * c[2]
            px, py, pz = c[0] - dot * rays[i, 0], c[1] - dot * rays[i, 1], c[2] - dot * rays[i, 2]
            dist = np.sqrt(px * px + py * py + pz * pz)
            res[k] = dist - radius_m
            scale = 1.0 / max(dist, 1e-12)
            jac[k, 0], jac[k, 1], jac[k, 2] = px * scale, py * scale, pz * scale
            k += 1


@numba.njit(cache=True, nogil=True)
def _robust_kernel(rays, triplets, tol_rad, trim_sigmas, floor_rad, max_rounds, keep):
    """Consensus, then trimmed least squares; fills ``keep`` (n,), returns axis, half angle
    (half < 0: fewer than 6 rays agree). See :func:`robust_sphere_fit`."""
    n = rays.shape[0]
    fit = _consensus_kernel(rays, triplets, tol_rad, keep)
    offsets, scratch = np.empty(n), np.empty(n)
    for _ in range(max_rounds):
        if keep.sum() < 6:
            fit[3] = -1.0
            return fit
        fit = _fit_cone_kernel(rays, keep)
        if fit[3] < 0:
            return fit
        k = 0
        for i in range(n):
            cosine = rays[i, 0] * fit[0] + rays[i, 1] * fit[1] + rays[i, 2] * fit[2]
            offsets[i] = np.arccos(min(max(cosine, -1.0), 1.0)) - fit[3]
            if keep[i]:
                scratch[k] = abs(offsets[i])
                k += 1
        sigma = max(1.4826 * np.median(scratch[:k]), floor_rad)
        changed = False
        for i in range(n):
            inside = abs(offsets[i]) < trim_sigmas * sigma
            if inside != keep[i]:
                keep[i] = inside
                changed = True
        if not changed:
            break
    if keep.sum() < 6:
        fit[3] = -1.0
    return fit


@functools.lru_cache(maxsize=64)
def _triplets(n: int) -> np.ndarray:
    """Evenly spread index triplets (k, 3) into n rays ordered around a silhouette."""
    spacings = sorted({max(n // 8, 1), max(n // 5, 1), max(n // 3, 1)})
    i = np.arange(n)
    return np.concatenate([np.stack([i, (i + s) % n, (i + 2 * s) % n], axis=1) for s in spacings])


def consensus_cone(rays: np.ndarray, tol_rad: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Inlier mask (n,), axis (3,) and half angle of the cone most rays (n, 3) agree on.

    The rays are ordered around the silhouette. Hypotheses come from evenly spread triplets of
    rays (the cone through three rays is exact); a ray within ``tol_rad`` of a hypothesis' cone
    supports it, a ray inside it costs nothing (an occluder or the image border may cut the
    silhouette), a ray outside it counts twice against it.
    """
    inliers = np.empty(len(rays), np.bool_)
    best = _consensus_kernel(np.ascontiguousarray(rays, dtype=np.float64),
                             _triplets(len(rays)), float(tol_rad), inliers)
    return inliers, best[:3], float(best[3])


def fit_cone(rays: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares cone (axis (3,), half angle) around the origin through unit rays (n, 3).

    On a cone e . a = cos(theta) for every ray e, linear in w = a / cos(theta): solve
    E w = 1 in the least-squares sense (the plane through the rays' tips on the unit sphere).

    Raises
    ------
    ValueError : the rays do not span a cone (fewer than three independent ones).
    """
    rays = np.ascontiguousarray(rays, dtype=np.float64)
    fit = _fit_cone_kernel(rays, np.ones(len(rays), np.bool_))
    if fit[3] < 0:
        raise ValueError("the rays do not determine a cone")
    return fit[:3], float(fit[3])


def cone_residuals(c: np.ndarray, rays: np.ndarray, radius_m: float):
    """Residuals (n,) |c x e_i| - R in metres and their Jacobian (n, 3) at a centre c (3,).

    The Jacobian row is the unit vector from the ray towards c.
    """
    rays = np.ascontiguousarray(rays, dtype=np.float64)
    res, jac = np.empty(len(rays)), np.empty((len(rays), 3))
    _cone_residuals_kernel(np.asarray(c, dtype=np.float64), rays, float(radius_m),
                           np.ones(len(rays), np.bool_), res, jac)
    return res, jac


class SphereFit(NamedTuple):
    """Result of :func:`robust_sphere_fit`.

    Attributes
    ----------
    centre : (3,) sphere centre, in the rays' frame, metres.
    inliers : (n,) rays used.
    rms_m : RMS of :func:`cone_residuals` at the inliers, metres.
    unit_covariance : (3, 3) (J^T J)^-1 of their Jacobian J (k, 3): the centre's covariance per
        unit residual variance (m^2).
    """

    centre: np.ndarray
    inliers: np.ndarray
    rms_m: float
    unit_covariance: np.ndarray


@numba.njit(cache=True, nogil=True)
def _sphere_kernel(rays, triplets, radius_m, tol_rad, trim_sigmas, floor_rad, max_rounds, keep):
    """(centre x, y, z, sum of squared residuals, then (J^T J)^-1 row by row) of
    :func:`robust_sphere_fit`; fills ``keep``; the sum is negative when there is no fit."""
    out = np.zeros(13)
    fit = _robust_kernel(rays, triplets, tol_rad, trim_sigmas, floor_rad, max_rounds, keep)
    if fit[3] < 0:
        out[3] = -1.0
        return out
    scale = radius_m / max(np.sin(fit[3]), 1e-9)
    c = fit[:3] * scale
    k = keep.sum()
    res, jac = np.empty(k), np.empty((k, 3))
    _cone_residuals_kernel(c, rays, radius_m, keep, res, jac)
    out[:3] = c
    out[3] = (res * res).sum()
    out[4:] = np.linalg.inv(jac.T @ jac).ravel()
    return out


@numba.njit(cache=True, nogil=True)
def unit_rays(xy):
    """Unit rays (n, 3) through normalized image points (n, 2) (x / z, y / z)."""
    rays = np.empty((xy.shape[0], 3))
    for i in range(xy.shape[0]):
        scale = 1.0 / np.sqrt(xy[i, 0] * xy[i, 0] + xy[i, 1] * xy[i, 1] + 1.0)
        rays[i, 0], rays[i, 1], rays[i, 2] = xy[i, 0] * scale, xy[i, 1] * scale, scale
    return rays


def robust_sphere_fit(rays: np.ndarray, radius_m: float, tol_rad: float, trim_sigmas: float,
                      floor_rad: float, max_rounds: int = 4) -> SphereFit | None:
    """Consensus cone, then least squares on its inliers, re-trimmed at ``trim_sigmas`` robust
    sigmas (no less than ``floor_rad``) up to ``max_rounds`` times.

    ``rays`` (n, 3) are unit rays ordered around the silhouette. The centre lies on the cone's
    axis at R / sin(theta). None with fewer than 6 inliers.
    """
    rays = np.ascontiguousarray(rays, dtype=np.float64)
    keep = np.empty(len(rays), np.bool_)
    out = _sphere_kernel(rays, _triplets(len(rays)), float(radius_m), float(tol_rad),
                         float(trim_sigmas), float(floor_rad), int(max_rounds), keep)
    if out[3] < 0:
        return None
    return SphereFit(out[:3], keep, float(np.sqrt(out[3] / keep.sum())), out[4:].reshape(3, 3))
