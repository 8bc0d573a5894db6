"""Dense depth from sparse depth samples, guided by the image (edge-aware, plane-exact).

Method: first-order normalised convolution of *inverse* depth under an edge-aware kernel.

- Inverse depth of a 3D plane seen by a pinhole camera is affine in the pixel coordinates
  (1/z = a x + b y + c), so a local affine fit of inverse depth reproduces walls, floors and
  tables exactly wherever their samples are spread enough, however slanted; a zeroth-order
  (weighted mean) interpolator or nearest-neighbour filling would flatten them.
- The fit at each pixel weights every sample by an edge-aware kernel: the separable domain
  transform of Gastal and Oliveira (SIGGRAPH 2011). Along a row, two pixels i < j are
  ``D(j) - D(i) = sum over the steps between them of (1 / sigma_s + |dI| / sigma_r)`` apart, with
  |dI| the L1 colour difference of neighbouring pixels; the kernel is ``exp(-(D(j) - D(i)))``.
  Weight leaks freely across smooth, uniform regions and hardly at all across colour edges, so
  the depth of one object does not bleed onto its neighbour. Horizontal and vertical passes
  alternate ``iterations`` times (each pass is exact, computed by two first-order recursions).
- Where the samples are too few or too close together to fix a slope, a ridge term pulls the fit
  towards the weighted mean (``slope_px``); where no weight arrives at all, the nearest sample's
  depth is used.
- The kernel sums run on a grid ``grid`` times coarser than the image (the guide averaged over
  grid cells, every sample keeping its exact coordinates in its moments); each cell's affine fit
  is evaluated at the cell's own pixels. Any positive weighting of samples on one plane fits that
  plane, so planes stay exact; colour edges are located to a grid cell.

Confidence falls with the distance (pixels) to the nearest sample: ``1 + peak * exp(-d / scale)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DensifyConfig:
    """Options of the sparse-to-dense interpolation (pixel sizes at width 518, scaled with the image).

    sigma_r, guide_blur_px and the grid were chosen on the dev splits
    (docs/decisions.md#colmap-prior-densification).
    """

    sigma_s: float = 120.0  # spatial reach of the kernel (pixels)
    sigma_r: float = 0.1  # colour difference (L1 over RGB in [0, 1]) that costs one kernel length
    iterations: int = 2  # horizontal + vertical pass pairs
    slope_px: float = 0.05  # ridge on the affine slope, for conditioning only (larger values bias planes)
    min_spread_px: float = 0.5  # samples spread less than this (kernel-weighted) fix no slope: weighted mean
    conf_scale_px: float = 12.0  # confidence falls by e over this distance to the nearest sample
    conf_peak: float = 20.0  # confidence 1 + peak at a sample, 1 far away
    guide_blur_px: float = 5.0  # blur of the guide: fine texture is no edge, object outlines stay
    grid: int = 2  # the kernel sums run on cells of grid x grid pixels (1: every pixel)


REFERENCE_WIDTH = 518


def recursive_pass(x: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Edge-aware sum along the last axis: ``y[..., j] = sum_i exp(-|D(j) - D(i)|) x[..., i]``.

    Args:
        x: (..., C, L) values (C channels share the kernel).
        step: (..., L - 1) domain distance between neighbours (>= 0), ``D(i+1) - D(i)``.
    Returns:
        (..., C, L) the kernel sums, computed exactly by a causal and an anti-causal recursion.
    """
    # scan axis first and contiguous: every step of the recursion reads and writes one block
    fwd = np.ascontiguousarray(np.moveaxis(x, -1, 0), dtype=np.float64)  # (L, ..., C), becomes the causal sum
    a = np.ascontiguousarray(np.moveaxis(np.exp(-step), -1, 0))[..., None]  # (L - 1, ..., 1)
    # anti-causal sum without the diagonal: bwd[j] = a[j] * (x[j + 1] + bwd[j + 1])
    bwd = np.zeros_like(fwd)
    for j in range(len(fwd) - 2, -1, -1):
        np.add(fwd[j + 1], bwd[j + 1], out=bwd[j])
        bwd[j] *= a[j]
    tmp = np.empty_like(fwd[0])
    for j in range(1, len(fwd)):
        np.multiply(a[j - 1], fwd[j - 1], out=tmp)
        fwd[j] += tmp
    fwd += bwd
    return np.moveaxis(fwd, 0, -1)


def domain_steps(guide: np.ndarray, sigma_s: float, sigma_r: float) -> tuple[np.ndarray, np.ndarray]:
    """Domain distances between neighbouring pixels of an (H, W, 3) guide image.

    Returns:
        horizontal (H, W - 1) and vertical (W, H - 1) steps ``1 / sigma_s + |dI|_1 / sigma_r``.
    """
    dh = np.abs(np.diff(guide, axis=1)).sum(-1)
    dv = np.abs(np.diff(guide, axis=0)).sum(-1).T
    return 1.0 / sigma_s + dh / sigma_r, 1.0 / sigma_s + dv / sigma_r


def edge_aware_sum(channels: np.ndarray, steps_h: np.ndarray, steps_v: np.ndarray, iterations: int) -> np.ndarray:
    """Alternate horizontal and vertical ``recursive_pass`` over (C, H, W) channels."""
    out = channels.transpose(1, 0, 2).astype(np.float64)  # (H, C, W): rows are batches
    for _ in range(iterations):
        out = recursive_pass(out, steps_h)  # along W
        out = recursive_pass(out.transpose(2, 1, 0), steps_v).transpose(2, 1, 0)  # along H
        out = out / max(float(np.abs(out).max()), 1e-300)  # rescale (the fit is scale-free), avoids overflow
    return out.transpose(1, 0, 2)


def densify_depth(pixels: np.ndarray, depth: np.ndarray, image: np.ndarray,
                  config: DensifyConfig = DensifyConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Dense depth and confidence of one view from its sparse depth samples.

    Args:
        pixels: (P, 2) sample positions (x, y), pixel centre (0, 0) top-left.
        depth: (P,) positive z-depth of the samples.
        image: (H, W, 3) RGB in [0, 1], the guide.
    Returns:
        depth (H, W) float32 > 0 and confidence (H, W) float32 in [1, 1 + peak].
    """
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    h, w = image.shape[:2]
    px = np.asarray(pixels, np.float64).reshape(-1, 2)
    z = np.asarray(depth, np.float64).reshape(-1)
    ok = np.isfinite(px).all(1) & np.isfinite(z) & (z > 0)
    px, z = px[ok], z[ok]
    col = np.rint(px[:, 0]).astype(np.int64)
    row = np.rint(px[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    px, z, col, row = px[inside], z[inside], col[inside], row[inside]
    if len(z) == 0:
        raise ValueError(f"densify_depth: no valid depth sample inside the {w}x{h} image")
    scale = w / REFERENCE_WIDTH
    q = 1.0 / z
    # coordinates in units of the image width keep the moments well conditioned
    u, v = px[:, 0] / w, px[:, 1] / w
    moments = np.stack([np.ones_like(q), u, v, q, u * u, u * v, v * v, u * q, v * q])  # (9, P)
    g = max(1, int(config.grid))
    hc, wc = -(-h // g), -(-w // g)
    channels = np.zeros((9, hc * wc))
    cell = (row // g) * wc + col // g
    for c in range(9):
        np.add.at(channels[c], cell, moments[c])
    guide = _cell_average(image.astype(np.float64), g)
    if config.guide_blur_px > 0:
        sigma = config.guide_blur_px * scale / g
        guide = gaussian_filter(guide, (sigma, sigma, 0))
    sh, sv = domain_steps(guide, config.sigma_s * scale / g, config.sigma_r)
    S = edge_aware_sum(channels.reshape(9, hc, wc), sh, sv, config.iterations).reshape(9, -1)
    # the affine fit of each cell about its centre, evaluated at each pixel of the cell
    cy, cx = np.divmod(np.arange(hc * wc), wc)
    cu, cv = (cx * g + (g - 1) / 2) / w, (cy * g + (g - 1) / 2) / w
    c0, a, b = affine_fit(S, cu, cv, (config.slope_px * scale / w) ** 2, config.min_spread_px * scale / w)
    ys, xs = np.divmod(np.arange(h * w), w)
    k = (ys // g) * wc + xs // g
    qd = c0[k] + a[k] * (xs / w - cu[k]) + b[k] * (ys / w - cv[k])
    # where no weight arrived (or the fit is undefined), the nearest sample's inverse depth
    has = np.zeros((h, w), bool)
    has[row, col] = True
    dist, (ir, ic) = distance_transform_edt(~has, return_indices=True)
    flat = row * w + col
    s0, sq = np.zeros(h * w), np.zeros(h * w)
    np.add.at(s0, flat, 1.0)
    np.add.at(sq, flat, q)
    nearest_q = np.where(s0 > 0, sq / np.maximum(s0, 1), 0.0).reshape(h, w)[ir, ic].reshape(-1)
    bad = ~np.isfinite(qd) | (S[0, k] <= 1e-290)
    qd = np.where(bad, nearest_q, qd)
    qd = np.clip(qd, 0.5 * q.min(), 2.0 * q.max())
    conf = 1.0 + config.conf_peak * np.exp(-dist / (config.conf_scale_px * scale))
    return (1.0 / qd).reshape(h, w).astype(np.float32), conf.astype(np.float32)


def _cell_average(image: np.ndarray, g: int) -> np.ndarray:
    """(H, W, C) averaged over g x g cells -> (ceil(H / g), ceil(W / g), C) (partial border cells too)."""
    if g == 1:
        return image
    h, w, c = image.shape
    hc, wc = -(-h // g), -(-w // g)
    pad = np.pad(image, ((0, hc * g - h), (0, wc * g - w), (0, 0)), mode="edge")
    return pad.reshape(hc, g, wc, g, c).mean((1, 3))


def affine_fit(S: np.ndarray, pu: np.ndarray, pv: np.ndarray, ridge: float,
               min_spread: float = 0.0) -> tuple[np.ndarray, ...]:
    """Weighted least-squares affine fit q = c + a (u - pu) + b (v - pv) from kernel-weighted moments.

    Args:
        S: (9, M) raw moments [1, u, v, q, uu, uv, vv, uq, vq] (sums of kernel weights times each).
        pu, pv: (M,) the expansion point of each fit (so ``c`` is the fitted value there).
        ridge: penalty on the slopes (a, b), in squared width-units relative to the total weight.
        min_spread: weighted spread of the samples (width-units, geometric mean of the covariance's
            axes) below which the fit is the weighted mean with zero slope.
    Returns:
        c, a, b, each (M,); NaN where no weight arrived.
    """
    with np.errstate(all="ignore"):
        m = S / np.where(S[0] > 0, S[0], np.nan)  # weighted means: the fit does not depend on the kernel's scale
    _, su, sv, sq, suu, suv, svv, suq, svq = m
    # moments about the expansion point
    cu, cv = su - pu, sv - pv
    cuu = suu - 2 * pu * su + pu * pu + ridge
    cvv = svv - 2 * pv * sv + pv * pv + ridge
    cuv = suv - pu * sv - pv * su + pu * pv
    bq, bu, bv = sq, suq - pu * sq, svq - pv * sq
    # symmetric normal equations [[1, cu, cv], [cu, cuu, cuv], [cv, cuv, cvv]] x = [bq, bu, bv], solved by the
    # adjugate (vectorised; ``np.linalg.solve`` is the test's twin)
    i00, i01, i02 = cuu * cvv - cuv * cuv, cv * cuv - cu * cvv, cu * cuv - cuu * cv
    i11, i12, i22 = cvv - cv * cv, cu * cv - cuv, cuu - cu * cu
    det = i00 + cu * i01 + cv * i02
    with np.errstate(all="ignore"):
        det = np.where(np.abs(det) > 1e-300, det, np.nan)
        c = (i00 * bq + i01 * bu + i02 * bv) / det
        a = (i01 * bq + i11 * bu + i12 * bv) / det
        b = (i02 * bq + i12 * bu + i22 * bv) / det
    # where the weight sits on (nearly) one point or one line, no slope is defined: the weighted mean
    spread = (cuu - ridge - cu * cu) * (cvv - ridge - cv * cv) - (cuv - cu * cv) ** 2  # det of the covariance
    flat = ~(spread > min_spread ** 4)
    return np.where(flat, sq, c), np.where(flat, 0.0, a), np.where(flat, 0.0, b)
