"""The one 3x3 symmetric eigen solver (cyclic Jacobi), for single matrices and batches, eigenvalues
ascending."""

from __future__ import annotations

import numpy as np
from numba import njit



@njit(cache=True)
def symmetric_eigen_3x3(a):
    """Ascending eigenvalues and unit eigenvectors (columns) of a symmetric 3x3 matrix.

    Cyclic Jacobi rotations: several times faster than a LAPACK call on
    matrices this small, and -- unlike the closed-form cubic -- accurate for
    the nearly repeated small eigenvalues of points on a line or a plane.
    """
    m = a.copy()
    v = np.empty((3, 3))
    jacobi_symmetric_3x3(m, v)
    values = np.array([m[0, 0], m[1, 1], m[2, 2]])
    order = np.argsort(values)
    return values[order], v[:, order]


@njit(cache=True, inline="always")
def _jacobi_rotation(app, aqq, apq, arp, arq):
    """The rotation zeroing ``m[p, q]`` (``r`` is the third index): the new
    ``m[p,p], m[q,q], m[r,p], m[r,q]`` and (c, s)."""
    theta = (aqq - app) / (2.0 * apq)
    if abs(theta) > 1e150:
        t = 0.5 / theta
    else:
        t = np.sign(theta) / (abs(theta) + np.sqrt(theta * theta + 1.0))
        if theta == 0.0:
            t = 1.0
    c = 1.0 / np.sqrt(t * t + 1.0)
    s = t * c
    return app - t * apq, aqq + t * apq, c * arp - s * arq, s * arp + c * arq, c, s


@njit(cache=True, inline="always")
def _jacobi_converged(a00, a01, a02, a11, a12, a22):
    off = a01**2 + a02**2 + a12**2
    diag = a00**2 + a11**2 + a22**2
    return off <= 1e-36 * diag or off == 0.0


@njit(cache=True, inline="always")
def _jacobi_sweep(a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22):
    """One cyclic sweep, pairs (0, 1), (0, 2), (1, 2), on the upper triangle ``a`` and the rotations'
    product ``v`` (row-major), all held as scalars (registers): returns the 15 updated values."""
    if a01 != 0.0:  # (p, q, r) = (0, 1, 2)
        a00, a11, a02, a12, c, s = _jacobi_rotation(a00, a11, a01, a02, a12)
        a01 = 0.0
        v00, v01 = c * v00 - s * v01, s * v00 + c * v01
        v10, v11 = c * v10 - s * v11, s * v10 + c * v11
        v20, v21 = c * v20 - s * v21, s * v20 + c * v21
    if a02 != 0.0:  # (0, 2, 1)
        a00, a22, a01, a12, c, s = _jacobi_rotation(a00, a22, a02, a01, a12)
        a02 = 0.0
        v00, v02 = c * v00 - s * v02, s * v00 + c * v02
        v10, v12 = c * v10 - s * v12, s * v10 + c * v12
        v20, v22 = c * v20 - s * v22, s * v20 + c * v22
    if a12 != 0.0:  # (1, 2, 0)
        a11, a22, a01, a02, c, s = _jacobi_rotation(a11, a22, a12, a01, a02)
        a12 = 0.0
        v01, v02 = c * v01 - s * v02, s * v01 + c * v02
        v11, v12 = c * v11 - s * v12, s * v11 + c * v12
        v21, v22 = c * v21 - s * v22, s * v21 + c * v22
    return a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22


@njit(cache=True)
def jacobi_symmetric_3x3(m, v):
    """In place: diagonalise the symmetric ``m`` (its upper triangle is read) by Jacobi sweeps, and store
    the rotations' product (the eigenvectors, columns in the order of ``m``'s diagonal) in ``v``.
    Allocation-free, for per-point kernels."""
    a00, a01, a02, a11, a12, a22 = m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]
    v00, v01, v02 = 1.0, 0.0, 0.0
    v10, v11, v12 = 0.0, 1.0, 0.0
    v20, v21, v22 = 0.0, 0.0, 1.0
    for _ in range(32):
        if _jacobi_converged(a00, a01, a02, a11, a12, a22):
            break
        a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22 = _jacobi_sweep(
            a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22)
    m[0, 0], m[1, 1], m[2, 2] = a00, a11, a22
    m[0, 1] = m[1, 0] = a01
    m[0, 2] = m[2, 0] = a02
    m[1, 2] = m[2, 1] = a12
    v[0, 0], v[0, 1], v[0, 2] = v00, v01, v02
    v[1, 0], v[1, 1], v[1, 2] = v10, v11, v12
    v[2, 0], v[2, 1], v[2, 2] = v20, v21, v22


@njit(cache=True)
def jacobi_symmetric_batch(upper, vectors, count):
    """:func:`jacobi_symmetric_3x3` on ``count`` matrices at once, bit for
    bit: ``upper`` (B, 6) holds ``m00, m01, m02, m11, m12, m22`` per matrix and
    is diagonalised in place; ``vectors`` (B, 9) receives the eigenvectors,
    row-major. Each sweep runs over all unconverged matrices, so the long
    division/square-root chains of different matrices overlap in the CPU
    instead of running one after another."""
    active = np.arange(count)
    for b in range(count):
        for e in range(9):
            vectors[b, e] = 1.0 if e % 4 == 0 else 0.0
    n_active = count
    for _ in range(32):
        kept = 0
        for t in range(n_active):
            b = active[t]
            a00, a01, a02 = upper[b, 0], upper[b, 1], upper[b, 2]
            a11, a12, a22 = upper[b, 3], upper[b, 4], upper[b, 5]
            if _jacobi_converged(a00, a01, a02, a11, a12, a22):
                continue
            a00, a01, a02, a11, a12, a22, v00, v01, v02, v10, v11, v12, v20, v21, v22 = _jacobi_sweep(
                a00, a01, a02, a11, a12, a22, vectors[b, 0], vectors[b, 1], vectors[b, 2],
                vectors[b, 3], vectors[b, 4], vectors[b, 5], vectors[b, 6], vectors[b, 7], vectors[b, 8])
            upper[b, 0], upper[b, 1], upper[b, 2] = a00, a01, a02
            upper[b, 3], upper[b, 4], upper[b, 5] = a11, a12, a22
            vectors[b, 0], vectors[b, 1], vectors[b, 2] = v00, v01, v02
            vectors[b, 3], vectors[b, 4], vectors[b, 5] = v10, v11, v12
            vectors[b, 6], vectors[b, 7], vectors[b, 8] = v20, v21, v22
            active[kept] = b
            kept += 1
        n_active = kept
        if n_active == 0:
            break


@njit(cache=True)
def _float_less(a, b):
    """Numba's (and NumPy's) sort order for floats: NaN last."""
    return a < b or (np.isnan(b) and not np.isnan(a))


@njit(cache=True)
def diagonal_order(m, order):
    """``order`` := ``np.argsort([m[0,0], m[1,1], m[2,2]])`` (a stable
    insertion sort, which is what ``np.argsort`` runs on three values)."""
    order[0] = 0
    order[1] = 1
    order[2] = 2
    for i in range(1, 3):
        k = order[i]
        value = m[k, k]
        j = i
        while j > 0 and _float_less(value, m[order[j - 1], order[j - 1]]):
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
