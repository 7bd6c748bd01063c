"""Terrain: a plane with slope, smooth hills and small-scale roughness.

``h(x, y) = base + gx x + gy y + sum_k A_k sin(kx_k x + ky_k y + phase_k)``

The ground is never a perfect plane on purpose: a flat ground lets
point-to-point ICP cheat (kiss-icp ends ~25% off on one). Hills and roughness
are kept as separate wave tables so the ray caster can march against the
smooth part and refine on the full surface.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# plane = [base, gx, gy]; waves = (K, 4) rows [amplitude, kx, ky, phase]


@njit(cache=True)
def wave_height(waves, x, y):
    h = 0.0
    for k in range(waves.shape[0]):
        h += waves[k, 0] * np.sin(waves[k, 1] * x + waves[k, 2] * y + waves[k, 3])
    return h


@njit(cache=True)
def terrain_height(plane, hills, rough, x, y):
    return plane[0] + plane[1] * x + plane[2] * y + wave_height(hills, x, y) + wave_height(rough, x, y)


@njit(cache=True)
def terrain_derivatives(plane, hills, rough, x, y):
    """Height, gradient (hx, hy) and Hessian (hxx, hxy, hyy) at (x, y)."""
    h = plane[0] + plane[1] * x + plane[2] * y
    hx = plane[1]
    hy = plane[2]
    hxx = 0.0
    hxy = 0.0
    hyy = 0.0
    for waves in (hills, rough):
        for k in range(waves.shape[0]):
            a, kx, ky, ph = waves[k, 0], waves[k, 1], waves[k, 2], waves[k, 3]
            arg = kx * x + ky * y + ph
            s = np.sin(arg)
            c = np.cos(arg)
            h += a * s
            hx += a * kx * c
            hy += a * ky * c
            hxx -= a * kx * kx * s
            hxy -= a * kx * ky * s
            hyy -= a * ky * ky * s
    return h, hx, hy, hxx, hxy, hyy


def wave_table(rng: np.random.Generator, count: int, amplitude: float, wavelength: tuple[float, float]) -> np.ndarray:
    """Random waves with total amplitude ``amplitude`` and wavelengths in a range."""
    if count == 0:
        return np.zeros((0, 4))
    lengths = rng.uniform(*wavelength, size=count)
    headings = rng.uniform(0.0, np.pi, size=count)
    k = 2.0 * np.pi / lengths
    amps = rng.uniform(0.5, 1.0, size=count)
    amps *= amplitude / amps.sum()
    return np.column_stack([amps, k * np.cos(headings), k * np.sin(headings), rng.uniform(0, 2 * np.pi, count)])


def max_slope(waves: np.ndarray) -> float:
    """Upper bound of |grad| contributed by a wave table (its Lipschitz constant)."""
    if waves.shape[0] == 0:
        return 0.0
    return float(np.sum(np.abs(waves[:, 0]) * np.hypot(waves[:, 1], waves[:, 2])))
