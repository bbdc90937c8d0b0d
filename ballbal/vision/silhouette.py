"""The ball's silhouette in a region: the largest blob of the probability map, then sub-pixel
edge points along rays from its centroid.

Coordinates are full-resolution pixels of the region; the probability map is at half resolution
(its pixel i centred at full-resolution 2 i + 0.5). The edge is located coarsely where the
smoothed probability falls through one half, then finely where the full-resolution colour is
half-way between the ball's and the background's (the 50 % coverage point), so it does not
depend on the colour model's threshold. Compiled: the labelling and the walk along the rays are
the detector's inner loops.
"""

from __future__ import annotations

import functools

import cv2
from ballbal._numba import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _find_root(parent, a):
    """Root of ``a`` in a union-find forest, halving the path on the way."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def _largest_blob_kernel(prob, threshold):
    """Stats (area, sum x, sum y, x0, y0, x1, y1) of the largest 8-connected blob of
    ``prob`` (h, w) > ``threshold``; area 0 when there is none.

    Run-length labelling: the runs of each row are joined (union-find) to the runs of the row
    above that touch them, diagonals included; then the runs' stats are summed per root.
    """
    h, w = prob.shape
    capacity = h * ((w + 1) // 2) + 1
    row, first, stop = np.empty(capacity, np.int32), np.empty(capacity, np.int32), np.empty(capacity, np.int32)
    parent = np.empty(capacity, np.int32)
    n, above_begin, above_end = 0, 0, 0
    for i in range(h):
        begin, q, j = n, above_begin, 0
        while j < w:
            if prob[i, j] <= threshold:
                j += 1
                continue
            s = j
            while j < w and prob[i, j] > threshold:
                j += 1
            row[n], first[n], stop[n], parent[n] = i, s, j, n
            # runs above that end before this one starts touch no later run either
            while q < above_end and stop[q] < s:
                q += 1
            k = q
            while k < above_end and first[k] <= j:
                a, b = _find_root(parent, n), _find_root(parent, k)
                if a != b:
                    parent[max(a, b)] = min(a, b)
                k += 1
            n += 1
        above_begin, above_end = begin, n
    stats = np.zeros((n + 1, 7))
    for r in range(n):
        k = _find_root(parent, r)
        length = stop[r] - first[r]
        if stats[k, 0] == 0:
            stats[k, 3], stats[k, 4], stats[k, 5], stats[k, 6] = w, h, -1.0, -1.0
        stats[k, 0] += length
        stats[k, 1] += 0.5 * (first[r] + stop[r] - 1) * length
        stats[k, 2] += row[r] * length
        stats[k, 3] = min(stats[k, 3], first[r])
        stats[k, 4] = min(stats[k, 4], row[r])
        stats[k, 5] = max(stats[k, 5], stop[r] - 1)
        stats[k, 6] = max(stats[k, 6], row[r])
    best = n  # the all-zero row: no blob
    for k in range(n):
        if stats[k, 0] > stats[best, 0]:
            best = k
    return stats[best]


def largest_blob(prob: np.ndarray, min_area: int):
    """The largest 8-connected blob of ``prob`` (h, w) uint8 > 127: centroid (2,) (x, y),
    equivalent radius and bounding box (x, y, width, height), in the map's pixels; None when
    it has fewer than ``min_area`` pixels."""
    area, sum_x, sum_y, x0, y0, x1, y1 = _largest_blob_kernel(prob, 127)
    if area < max(min_area, 1):
        return None
    width, height = int(x1 - x0) + 1, int(y1 - y0) + 1
    return (np.array([sum_x / area, sum_y / area]), max(np.sqrt(area / np.pi), max(width, height) / 2.0),
            (int(x0), int(y0), width, height))


@numba.njit(cache=True, nogil=True)
def _bilinear(image, x, y):
    """Bilinear sample of a one-channel ``image`` (h, w) at (x, y), clamped to the border."""
    h, w = image.shape
    x = min(max(x, 0.0), w - 1.001)
    y = min(max(y, 0.0), h - 1.001)
    i, j = int(y), int(x)
    fy, fx = y - i, x - j
    top = (1 - fx) * image[i, j] + fx * image[i, j + 1]
    return top + fy * ((1 - fx) * image[i + 1, j] + fx * image[i + 1, j + 1] - top)


@numba.njit(cache=True, nogil=True)
def _bilinear3(image, x, y, out):
    """Bilinear sample into ``out`` (3,) of a colour ``image`` (h, w, 3) at an inside (x, y)."""
    i, j = int(y), int(x)
    fy, fx = y - i, x - j
    w00, w01, w10, w11 = (1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx
    for ch in range(3):
        out[ch] = (w00 * image[i, j, ch] + w01 * image[i, j + 1, ch]
                   + w10 * image[i + 1, j, ch] + w11 * image[i + 1, j + 1, ch])


@numba.njit(cache=True, nogil=True)
def _coverage_share(bgr, x, y, outer, diff, inv_contrast2, colour):
    """Where the colour at (x, y) lies between ``outer`` (0) and ``outer + diff`` (1)."""
    _bilinear3(bgr, x, y, colour)
    share = 0.0
    for ch in range(3):
        share += (colour[ch] - outer[ch]) * diff[ch]
    return share * inv_contrast2


@numba.njit(cache=True, nogil=True)
def _coarse_edge(smooth_half, hx, hy, dx, dy, r_start, r_stop):
    """First radius (half-resolution pixels) in [r_start, r_stop] at which the smoothed
    probability falls through one half along a ray, -1 if none: steps of 2 px, then 0.5 px
    inside the step that crossed, linear interpolation in the last one."""
    step, sub = 2.0, 0.5
    previous = _bilinear(smooth_half, hx + dx * r_start, hy + dy * r_start)
    if previous < 127.5:
        return -1.0
    r = r_start
    while r < r_stop:
        value = _bilinear(smooth_half, hx + dx * (r + step), hy + dy * (r + step))
        if value < 127.5:
            for _ in range(4):
                value = _bilinear(smooth_half, hx + dx * (r + sub), hy + dy * (r + sub))
                if value < 127.5:
                    return r + sub * (previous - 127.5) / max(previous - value, 1e-6)
                previous, r = value, r + sub
            return r  # rounding: the crossing is at the step's end
        previous, r = value, r + step
    return -1.0


@numba.njit(cache=True, nogil=True)
def _silhouette_kernel(smooth_half, bgr, origin_x, origin_y, width, height, cx, cy, radius,
                       dirs, window_px, min_contrast_dn, out):
    """Fills ``out`` (n, 3) with x, y, valid (1/0) per ray; see :func:`silhouette_points`."""
    hx, hy = (cx - 0.5) / 2.0, (cy - 0.5) / 2.0  # centre in half-resolution pixels
    fine_step = 0.25
    n_fine = int(2.0 * window_px / fine_step) + 1
    stride = 4 if (n_fine - 1) % 4 == 0 else 1  # fine samples per 1 px scan step
    crop_h, crop_w = bgr.shape[0], bgr.shape[1]
    inner, outer, diff, colour = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(dirs.shape[0]):
        dx, dy = dirs[k, 0], dirs[k, 1]
        out[k, 2] = 0.0
        coarse = 2.0 * _coarse_edge(smooth_half, hx, hy, dx, dy, 0.1 * radius, 0.8 * radius + 2.0)
        if coarse < 0:
            continue
        # the fine window in the colour crop's pixels; rays whose window leaves the crop are out
        x0, y0 = cx - origin_x + dx * (coarse - window_px), cy - origin_y + dy * (coarse - window_px)
        x1, y1 = x0 + dx * 2.0 * window_px, y0 + dy * 2.0 * window_px
        if not (0.0 <= min(x0, x1) and max(x0, x1) < crop_w - 1.001
                and 0.0 <= min(y0, y1) and max(y0, y1) < crop_h - 1.001):
            continue
        # inside and outside colour: the mean of the two samples at each end of the window
        _bilinear3(bgr, x0, y0, inner)
        _bilinear3(bgr, x0 + dx * fine_step, y0 + dy * fine_step, colour)
        for ch in range(3):
            inner[ch] = 0.5 * (inner[ch] + colour[ch])
        _bilinear3(bgr, x1, y1, outer)
        _bilinear3(bgr, x1 - dx * fine_step, y1 - dy * fine_step, colour)
        contrast2 = 0.0
        for ch in range(3):
            outer[ch] = 0.5 * (outer[ch] + colour[ch])
            diff[ch] = inner[ch] - outer[ch]
            contrast2 += diff[ch] * diff[ch]
        if contrast2 < min_contrast_dn * min_contrast_dn:
            continue
        inv_c2 = 1.0 / contrast2
        # the first fine sample below one half: scan every ``stride`` samples, then step in
        share_prev = _coverage_share(bgr, x0, y0, outer, diff, inv_c2, colour)
        if share_prev < 0.5:
            continue
        m_prev, found = 0, -1
        for m in range(stride, n_fine, stride):
            t = m * fine_step
            share = _coverage_share(bgr, x0 + dx * t, y0 + dy * t, outer, diff, inv_c2, colour)
            if share < 0.5:
                for mm in range(m_prev + 1, m + 1):
                    if mm < m:
                        tt = mm * fine_step
                        s = _coverage_share(bgr, x0 + dx * tt, y0 + dy * tt, outer, diff,
                                            inv_c2, colour)
                    else:
                        s = share
                    if s < 0.5:
                        found = mm - 1 + (share_prev - 0.5) / max(share_prev - s, 1e-9)
                        break
                    share_prev = s
                break
            m_prev, share_prev = m, share
        if found < 0:
            continue
        fine = coarse - window_px + found * fine_step
        x, y = cx + dx * fine, cy + dy * fine
        if 4.0 < x < width - 5.0 and 4.0 < y < height - 5.0:
            out[k, 0], out[k, 1], out[k, 2] = x, y, 1.0


@functools.lru_cache(maxsize=8)
def _directions(n: int) -> np.ndarray:
    """Unit image directions (n, 2) evenly around a circle."""
    angles = np.arange(n) * (2.0 * np.pi / n)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def silhouette_points(prob_half: np.ndarray, bgr: np.ndarray, origin: tuple[int, int],
                      size: tuple[int, int], centre: np.ndarray, radius: float, n_rays: int,
                      window_px: float = 4.0, min_contrast_dn: float = 12.0) -> np.ndarray:
    """Sub-pixel silhouette points (k, 2) along ``n_rays`` rays from a blob's ``centre`` (2,).

    Coordinates are full-resolution pixels of a region of ``size`` (width, height) whose
    probability map at half resolution is ``prob_half`` (pixel i centred at 2 i + 0.5);
    ``bgr`` (h, w, 3) is the colour of a crop of that region whose corner is at ``origin``
    (x, y). Coarse: where the smoothed probability first falls through one half, from 0.2 to
    1.6 radii. Fine: where the colour is half-way between the colours ``window_px`` inside and
    outside the coarse edge (projected on their difference, located to a quarter pixel) -- the
    50 % coverage point, free of the colour model's threshold. Points near the region's border
    (a cut silhouette), whose window leaves the crop, or with too little contrast are left out.
    Compiled: this walk along the rays is the detector's inner loop.
    """
    out = np.empty((n_rays, 3))
    _silhouette_kernel(cv2.blur(prob_half, (3, 3)), bgr, float(origin[0]), float(origin[1]),
                       float(size[0]), float(size[1]), float(centre[0]), float(centre[1]),
                       float(radius), _directions(n_rays), float(window_px),
                       float(min_contrast_dn), out)
    return out[out[:, 2] > 0, :2]
