"""The 3x3 symmetric eigen solvers: cyclic Jacobi (every eigenpair, eigenvalues ascending) and the
closed form of a plane's normal (the smallest eigenvalue's vector, where it is well defined)."""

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
def smallest_eigenvector_3x3(a00, a01, a02, a11, a12, a22):
    """The unit eigenvector of the smallest eigenvalue of the symmetric 3x3 matrix with upper triangle
    ``a00 a01 a02 / a11 a12 / a22``, and whether it is well defined: ``(n0, n1, n2, ok)``.

    Closed form, 4.6-5.8x faster than the Jacobi rotations (``bench/plane_normals.py``), for a plane's normal: the smallest
    eigenvalue from the characteristic cubic (Smith, "Eigenvalues of a symmetric 3x3 matrix", CACM
    1961), then the largest cross product of two rows of ``A - lambda I``, which spans its null space.
    The eigenvalue's rounding (a few ulps of the eigenvalues' spread) tilts the vector by that over the
    gap to the middle eigenvalue: negligible for a plane, whose smallest eigenvalue stands apart. Where
    it does not (points on a line, or all eigenvalues equal) ``ok`` is False and the caller asks the
    Jacobi rotations instead. The sign is the cross product's.
    """
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p_sq = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    if not p_sq > 0.0:  # a multiple of the identity, or not finite
        return 0.0, 0.0, 0.0, False
    p = np.sqrt(p_sq)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = min(max(det / (2.0 * p_sq * p), -1.0), 1.0)
    smallest = q + 2.0 * p * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
    r00 = a00 - smallest
    r11 = a11 - smallest
    r22 = a22 - smallest
    # the rows' cross products: row 0 x row 1, row 0 x row 2, row 1 x row 2
    x0, x1, x2 = a01 * a12 - a02 * r11, a02 * a01 - r00 * a12, r00 * r11 - a01 * a01
    y0, y1, y2 = a01 * r22 - a02 * a12, a02 * a02 - r00 * r22, r00 * a12 - a01 * a02
    z0, z1, z2 = r11 * r22 - a12 * a12, a12 * a02 - a01 * r22, a01 * a12 - r11 * a02
    nx = x0 * x0 + x1 * x1 + x2 * x2
    ny = y0 * y0 + y1 * y1 + y2 * y2
    nz = z0 * z0 + z1 * z1 + z2 * z2
    if nx >= ny and nx >= nz:
        best, v0, v1, v2 = nx, x0, x1, x2
    elif ny >= nz:
        best, v0, v1, v2 = ny, y0, y1, y2
    else:
        best, v0, v1, v2 = nz, z0, z1, z2
    # the largest cross product is about (l_max - l_min)(l_mid - l_min): well defined while the gap
    # l_mid - l_min is at least about 1e-4 of the spread p (on planes the vector is then within 2e-10
    # rad of the rotations', bench/plane_normals.py)
    if not best > 1e-8 * p_sq * p_sq:
        return 0.0, 0.0, 0.0, False
    scale = 1.0 / np.sqrt(best)
    return v0 * scale, v1 * scale, v2 * scale, True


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
