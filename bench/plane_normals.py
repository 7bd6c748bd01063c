#!/usr/bin/env python
"""A plane's normal: the closed form against the Jacobi rotations, ns per scatter matrix.

Scatters of five points on noisy planes of random size, orientation and position (the plane fits'
neighbourhoods), in batches of 256: ``smallest_eigenvector_3x3`` against ``jacobi_symmetric_3x3``
followed by picking the smallest eigenvalue's column, as ``fit_plane_normals`` did. Prints both, their
ratio, and the largest angle between the two normals.

    python bench/plane_normals.py
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from numba import njit

from lo_core.features.eigen import diagonal_order, jacobi_symmetric_3x3, smallest_eigenvector_3x3


@njit(cache=True)
def closed_form_normals(upper, out):
    for b in range(upper.shape[0]):
        n0, n1, n2, ok = smallest_eigenvector_3x3(upper[b, 0], upper[b, 1], upper[b, 2], upper[b, 3], upper[b, 4],
                                                  upper[b, 5])
        out[b, 0], out[b, 1], out[b, 2] = n0, n1, n2


@njit(cache=True)
def jacobi_normals(upper, out):
    m = np.empty((3, 3))
    v = np.empty((3, 3))
    order = np.empty(3, dtype=np.int64)
    for b in range(upper.shape[0]):
        m[0, 0], m[0, 1], m[0, 2] = upper[b, 0], upper[b, 1], upper[b, 2]
        m[1, 1], m[1, 2], m[2, 2] = upper[b, 3], upper[b, 4], upper[b, 5]
        m[1, 0], m[2, 0], m[2, 1] = m[0, 1], m[0, 2], m[1, 2]
        jacobi_symmetric_3x3(m, v)
        diagonal_order(m, order)
        out[b, 0], out[b, 1], out[b, 2] = v[0, order[0]], v[1, order[0]], v[2, order[0]]


def plane_scatters(rng, count: int) -> np.ndarray:
    upper = np.empty((count, 6))
    for b in range(count):
        extent = rng.uniform(0.2, 2.0, 2)
        points = rng.normal(size=(5, 3)) * [extent[0], extent[1], rng.uniform(0.002, 0.05)]
        rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        points = points @ rotation.T + rng.normal(0.0, 30.0, 3)
        d = points - points.mean(axis=0)
        s = d.T @ d / 5
        upper[b] = s[0, 0], s[0, 1], s[0, 2], s[1, 1], s[1, 2], s[2, 2]
    return upper


def nanoseconds(kernel, upper, out, repeats: int) -> float:
    kernel(upper, out)
    started = time.perf_counter()
    for _ in range(repeats):
        kernel(upper, out)
    return (time.perf_counter() - started) / repeats / len(upper) * 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=2000)
    args = parser.parse_args(argv)
    upper = plane_scatters(np.random.default_rng(0), 256)
    closed, jacobi = np.empty((256, 3)), np.empty((256, 3))
    rounds = [(nanoseconds(jacobi_normals, upper, jacobi, args.repeats),
               nanoseconds(closed_form_normals, upper, closed, args.repeats)) for _ in range(3)]
    angle = np.linalg.norm(np.cross(closed, jacobi), axis=1).max()  # the sine, exact near 0 (arccos is not)
    for j, c in rounds:
        print(f"Jacobi {j:.0f} ns, closed form {c:.0f} ns per matrix: {j / c:.2f}x")
    print(f"largest angle between the two normals: {angle:.1e} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
