"""Weighted least-squares registration of matched features (paper Sec. III-D).

Every residual type shares the same residual ``r = p_i - X p_j`` (target point
``p_i``, source point ``p_j`` in the source frame, pose ``X`` taking source to
target); the types differ only in the 3x3 weight ``Lambda``:

====================== ===============================================
point_to_point          ``I``
point_to_line           ``I - d_i d_i^T``           (``d_i``: edge direction)
point_to_plane          ``n_i n_i^T``
pseudo_point_to_plane   ``(1 - eps) n_i n_i^T + eps I``
plane_to_plane          ``n_i n_i^T + R n_j n_j^T R^T``
pseudo_plane_to_plane   ``(1 - eps)(n_i n_i^T + R n_j n_j^T R^T) + 2 eps I``
====================== ===============================================

Directions and normals must be unit vectors; nothing here normalises them.

**Perturbation.** Poses are updated on the left, ``X <- exp(delta) X`` with the
twist ``delta = (rho, phi)`` of :mod:`lo_core.se3` (translation first). With
``q = X p_j`` the residual ``p_i - exp(delta) q`` has the 3x6 Jacobian
``J = [-I | hat(q)]`` at ``delta = 0``. For the plane-to-plane weights,
``Lambda`` depends on ``R``; Gauss-Newton here treats ``dLambda/ddelta`` as
zero and re-evaluates ``Lambda`` at every iterate, as Generalized-ICP does.

**Robust loss.** With ``s = |r|_Lambda = sqrt(r^T Lambda r)`` and scale ``c``,
each correspondence contributes ``rho(s)`` to the cost and is weighted by the
IRLS weight ``w(s) = rho'(s) / s`` in ``H = sum w J^T Lambda J`` and
``g = sum w J^T Lambda r``; the step solves ``H delta = -g``.

**Division of labour.** :func:`solve_pose` works on *fixed* correspondences:
re-association is the caller's outer loop (match, solve, re-match with the new
pose, ...): :class:`lo_core.matching.Registration` runs that loop, as the
reference does (re-associate, then at most a few solver steps), carrying the
Levenberg-Marquardt damping from round to round through
:func:`solve_pose_damped`. This keeps every kernel free of callbacks.

Codes, not strings, cross into Numba; :func:`registration_codes` maps names.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from lo_core.se3 import se3_exp

# Residual types (weights Lambda), one code per correspondence.
POINT_TO_POINT = 0
POINT_TO_LINE = 1
POINT_TO_PLANE = 2
PSEUDO_POINT_TO_PLANE = 3
PLANE_TO_PLANE = 4
PSEUDO_PLANE_TO_PLANE = 5

# Robust losses rho(s) on s = |r|_Lambda with scale c.
ROBUST_NONE = 0  # s^2 / 2
ROBUST_HUBER = 1  # s^2 / 2 for s <= c, else c (s - c / 2)
ROBUST_CAUCHY = 2  # c^2 / 2 log(1 + (s / c)^2)
ROBUST_GEMAN_MCCLURE = 3  # s^2 / 2 / (1 + (s / c)^2)

# Linear solvers of the normal equations.
GAUSS_NEWTON = 0
LEVENBERG_MARQUARDT = 1

# Outcome of solve_pose.
STATUS_CONVERGED = 0
STATUS_MAX_ITERATIONS = 1
STATUS_TOO_FEW_ASSOCIATIONS = 2
STATUS_DIVERGED = 3

RESIDUAL_CODES = {
    "point_to_point": POINT_TO_POINT,
    "point_to_line": POINT_TO_LINE,
    "point_to_plane": POINT_TO_PLANE,
    "pseudo_point_to_plane": PSEUDO_POINT_TO_PLANE,
    "plane_to_plane": PLANE_TO_PLANE,
    "pseudo_plane_to_plane": PSEUDO_PLANE_TO_PLANE,
}
ROBUST_CODES = {
    "none": ROBUST_NONE,
    "huber": ROBUST_HUBER,
    "cauchy": ROBUST_CAUCHY,
    "geman_mcclure": ROBUST_GEMAN_MCCLURE,
}
SOLVER_CODES = {"gauss_newton": GAUSS_NEWTON, "levenberg_marquardt": LEVENBERG_MARQUARDT}
STATUS_NAMES = {
    STATUS_CONVERGED: "converged",
    STATUS_MAX_ITERATIONS: "max_iterations",
    STATUS_TOO_FEW_ASSOCIATIONS: "too_few_associations",
    STATUS_DIVERGED: "diverged",
}

# Eigenvalues below this fraction of the largest are treated as zero by the
# step: the pose is left unchanged along directions the data does not see.
_RELATIVE_EIGEN_FLOOR = 1e-12
#: Levenberg-Marquardt's first damping: Ceres' default trust region radius 1e4, as 1 / radius
LM_INITIAL_DAMPING = 1e-4
_LM_MAX_LAMBDA = 1e12


def registration_codes(
    residual: str = "point_to_plane", robust: str = "huber", solver: str = "gauss_newton"
) -> tuple[int, int, int]:
    """Integer codes of a residual type, robust loss and solver named as in the configs."""
    for name, table, kind in (
        (residual, RESIDUAL_CODES, "residual"),
        (robust, ROBUST_CODES, "robust loss"),
        (solver, SOLVER_CODES, "solver"),
    ):
        if name not in table:
            raise ValueError(f"unknown {kind} {name!r}; expected one of {sorted(table)}")
    return RESIDUAL_CODES[residual], ROBUST_CODES[robust], SOLVER_CODES[solver]


# --------------------------------------------------------------------------- residuals


@njit(cache=True)
def point_residuals(pose, source_points, target_points):
    """``r = p_i - X p_j`` for each of the N correspondences, (N,3)."""
    n = source_points.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        for a in range(3):
            moved = (
                pose[a, 0] * source_points[k, 0]
                + pose[a, 1] * source_points[k, 1]
                + pose[a, 2] * source_points[k, 2]
                + pose[a, 3]
            )
            out[k, a] = target_points[k, a] - moved
    return out


@njit(cache=True)
def _jacobian_into(out, pose, source_point):
    """``[-I | hat(X p_j)]``: d r / d delta under ``X <- exp(delta) X``."""
    p0 = source_point[0]
    p1 = source_point[1]
    p2 = source_point[2]
    qx = pose[0, 0] * p0 + pose[0, 1] * p1 + pose[0, 2] * p2 + pose[0, 3]
    qy = pose[1, 0] * p0 + pose[1, 1] * p1 + pose[1, 2] * p2 + pose[1, 3]
    qz = pose[2, 0] * p0 + pose[2, 1] * p1 + pose[2, 2] * p2 + pose[2, 3]
    for a in range(3):
        for b in range(6):
            out[a, b] = 0.0
        out[a, a] = -1.0
    out[0, 4] = -qz
    out[0, 5] = qy
    out[1, 3] = qz
    out[1, 5] = -qx
    out[2, 3] = -qy
    out[2, 4] = qx


@njit(cache=True)
def residual_jacobians(pose, source_points):
    """(N,3,6) Jacobians of ``r = p_i - X p_j`` w.r.t. the left perturbation delta."""
    n = source_points.shape[0]
    out = np.empty((n, 3, 6))
    for k in range(n):
        _jacobian_into(out[k], pose, source_points[k])
    return out


@njit(cache=True)
def _weight_entries(residual_type, pose, k, target_vectors, source_normals, eps):
    """Upper triangle ``(l00, l01, l02, l11, l12, l22)`` of ``Lambda`` for correspondence k."""
    if residual_type == POINT_TO_POINT:
        return 1.0, 0.0, 0.0, 1.0, 0.0, 1.0
    d0 = target_vectors[k, 0]
    d1 = target_vectors[k, 1]
    d2 = target_vectors[k, 2]
    if residual_type == POINT_TO_LINE:
        return 1.0 - d0 * d0, -d0 * d1, -d0 * d2, 1.0 - d1 * d1, -d1 * d2, 1.0 - d2 * d2
    if residual_type == POINT_TO_PLANE:
        return d0 * d0, d0 * d1, d0 * d2, d1 * d1, d1 * d2, d2 * d2
    if residual_type == PSEUDO_POINT_TO_PLANE:
        c = 1.0 - eps
        return (
            c * (d0 * d0) + eps, c * (d0 * d1), c * (d0 * d2),
            c * (d1 * d1) + eps, c * (d1 * d2), c * (d2 * d2) + eps,
        )
    if residual_type == PLANE_TO_PLANE or residual_type == PSEUDO_PLANE_TO_PLANE:
        # The source normal rotated into the target frame: m = R n_j.
        n0 = source_normals[k, 0]
        n1 = source_normals[k, 1]
        n2 = source_normals[k, 2]
        m0 = pose[0, 0] * n0 + pose[0, 1] * n1 + pose[0, 2] * n2
        m1 = pose[1, 0] * n0 + pose[1, 1] * n1 + pose[1, 2] * n2
        m2 = pose[2, 0] * n0 + pose[2, 1] * n1 + pose[2, 2] * n2
        l00 = d0 * d0 + m0 * m0
        l01 = d0 * d1 + m0 * m1
        l02 = d0 * d2 + m0 * m2
        l11 = d1 * d1 + m1 * m1
        l12 = d1 * d2 + m1 * m2
        l22 = d2 * d2 + m2 * m2
        if residual_type == PLANE_TO_PLANE:
            return l00, l01, l02, l11, l12, l22
        c = 1.0 - eps
        return (
            c * l00 + 2.0 * eps, c * l01, c * l02,
            c * l11 + 2.0 * eps, c * l12, c * l22 + 2.0 * eps,
        )
    # An unknown code poisons the correspondence, which the accumulators then skip.
    return np.nan, np.nan, np.nan, np.nan, np.nan, np.nan


@njit(cache=True)
def weight_matrices(residual_types, pose, target_vectors, source_normals, eps):
    """(N,3,3) weights ``Lambda``; ``residual_types`` is an (N,) array of codes.

    ``target_vectors`` holds edge directions ``d_i`` (point_to_line) or target
    normals ``n_i`` (planar types); ``source_normals`` (``n_j``, source frame) is
    read only by the plane-to-plane types. Unused rows may hold anything.
    """
    n = residual_types.shape[0]
    out = np.empty((n, 3, 3))
    for k in range(n):
        l00, l01, l02, l11, l12, l22 = _weight_entries(
            residual_types[k], pose, k, target_vectors, source_normals, eps
        )
        out[k, 0, 0] = l00
        out[k, 0, 1] = out[k, 1, 0] = l01
        out[k, 0, 2] = out[k, 2, 0] = l02
        out[k, 1, 1] = l11
        out[k, 1, 2] = out[k, 2, 1] = l12
        out[k, 2, 2] = l22
    return out


# --------------------------------------------------------------------------- robust losses


@njit(cache=True)
def robust_loss(robust_code, s, scale):
    """``rho(s)`` of the robust loss for a weighted residual norm ``s >= 0``."""
    if robust_code == ROBUST_HUBER:
        if s <= scale:
            return 0.5 * s * s
        return scale * (s - 0.5 * scale)
    if robust_code == ROBUST_CAUCHY:
        return 0.5 * scale * scale * np.log1p((s / scale) ** 2)
    if robust_code == ROBUST_GEMAN_MCCLURE:
        return 0.5 * s * s / (1.0 + (s / scale) ** 2)
    return 0.5 * s * s


@njit(cache=True)
def robust_weight(robust_code, s, scale):
    """IRLS weight ``rho'(s) / s`` of the robust loss (1 for the plain square)."""
    if robust_code == ROBUST_HUBER:
        if s <= scale:
            return 1.0
        return scale / s
    if robust_code == ROBUST_CAUCHY:
        return 1.0 / (1.0 + (s / scale) ** 2)
    if robust_code == ROBUST_GEMAN_MCCLURE:
        u = 1.0 + (s / scale) ** 2
        return 1.0 / (u * u)
    return 1.0


# --------------------------------------------------------------------------- normal equations


@njit(cache=True)
def _accumulate_one(H, g, residual, weight, jacobian, robust_code, robust_scale, lam_j):
    """Add one correspondence to (H, g); returns its cost, NaN if it was skipped."""
    r0 = residual[0]
    r1 = residual[1]
    r2 = residual[2]
    lr0 = weight[0, 0] * r0 + weight[0, 1] * r1 + weight[0, 2] * r2
    lr1 = weight[1, 0] * r0 + weight[1, 1] * r1 + weight[1, 2] * r2
    lr2 = weight[2, 0] * r0 + weight[2, 1] * r1 + weight[2, 2] * r2
    s_sq = r0 * lr0 + r1 * lr1 + r2 * lr2
    if not np.isfinite(s_sq):
        return np.nan
    for a in range(3):
        for b in range(6):
            if not np.isfinite(jacobian[a, b]):
                return np.nan
    # Rounding can make r^T Lambda r a hair negative for a PSD Lambda.
    s = np.sqrt(max(s_sq, 0.0))
    w = robust_weight(robust_code, s, robust_scale)
    # lam_j = Lambda J (3x6), then H += w J^T lam_j and g += w J^T Lambda r.
    for a in range(3):
        for b in range(6):
            lam_j[a, b] = (
                weight[a, 0] * jacobian[0, b]
                + weight[a, 1] * jacobian[1, b]
                + weight[a, 2] * jacobian[2, b]
            )
    for b in range(6):
        g[b] += w * (jacobian[0, b] * lr0 + jacobian[1, b] * lr1 + jacobian[2, b] * lr2)
        for c in range(b, 6):
            H[b, c] += w * (
                jacobian[0, b] * lam_j[0, c]
                + jacobian[1, b] * lam_j[1, c]
                + jacobian[2, b] * lam_j[2, c]
            )
    return robust_loss(robust_code, s, robust_scale)


@njit(cache=True)
def _mirror_upper(H):
    for b in range(6):
        for c in range(b + 1, 6):
            H[c, b] = H[b, c]


@njit(cache=True)
def accumulate_normal_equations(residuals, weights, jacobians, robust_code, robust_scale):
    """``(H, g, cost, used)`` from per-correspondence residuals, weights and Jacobians.

    ``H = sum w J^T Lambda J`` (6x6), ``g = sum w J^T Lambda r`` (6,),
    ``cost = sum rho(|r|_Lambda)``; correspondences with non-finite entries are
    skipped, and ``used`` counts the others.
    """
    H = np.zeros((6, 6))
    g = np.zeros(6)
    lam_j = np.empty((3, 6))
    cost = 0.0
    used = 0
    for k in range(residuals.shape[0]):
        c = _accumulate_one(
            H, g, residuals[k], weights[k], jacobians[k], robust_code, robust_scale, lam_j
        )
        if np.isfinite(c):
            cost += c
            used += 1
    _mirror_upper(H)
    return H, g, cost, used


@njit(cache=True)
def linearize(
    pose,
    source_points,
    target_points,
    target_vectors,
    source_normals,
    residual_types,
    eps,
    robust_code,
    robust_scale,
):
    """``(H, g, cost, used)`` at ``pose``: the solver's hot loop.

    Equal to :func:`accumulate_normal_equations` of :func:`point_residuals`,
    :func:`weight_matrices` and :func:`residual_jacobians`, but written out in
    scalars on the block form of ``J = [-I | Q]``, ``Q = hat(X p_j)``:
    ``J^T W J = [[W, -W Q], [-Q^T W, Q^T W Q]]`` and ``J^T W r = [-W r; Q^T W r]``,
    which is several times faster than the generic 3x6 products.
    """
    H = np.zeros((6, 6))
    g = np.zeros(6)
    cost = 0.0
    used = 0
    for k in range(source_points.shape[0]):
        p0 = source_points[k, 0]
        p1 = source_points[k, 1]
        p2 = source_points[k, 2]
        q0 = pose[0, 0] * p0 + pose[0, 1] * p1 + pose[0, 2] * p2 + pose[0, 3]
        q1 = pose[1, 0] * p0 + pose[1, 1] * p1 + pose[1, 2] * p2 + pose[1, 3]
        q2 = pose[2, 0] * p0 + pose[2, 1] * p1 + pose[2, 2] * p2 + pose[2, 3]
        r0 = target_points[k, 0] - q0
        r1 = target_points[k, 1] - q1
        r2 = target_points[k, 2] - q2
        l00, l01, l02, l11, l12, l22 = _weight_entries(
            residual_types[k], pose, k, target_vectors, source_normals, eps
        )
        lr0 = l00 * r0 + l01 * r1 + l02 * r2
        lr1 = l01 * r0 + l11 * r1 + l12 * r2
        lr2 = l02 * r0 + l12 * r1 + l22 * r2
        s_sq = r0 * lr0 + r1 * lr1 + r2 * lr2
        # Any NaN/inf in the point, target, vectors or pose reaches s_sq.
        if not np.isfinite(s_sq):
            continue
        s = np.sqrt(max(s_sq, 0.0))  # rounding can make r^T Lambda r a hair negative
        w = robust_weight(robust_code, s, robust_scale)
        cost += robust_loss(robust_code, s, robust_scale)
        used += 1
        w00 = w * l00
        w01 = w * l01
        w02 = w * l02
        w11 = w * l11
        w12 = w * l12
        w22 = w * l22
        # A = W Q with Q = [[0, -q2, q1], [q2, 0, -q0], [-q1, q0, 0]].
        a00 = w01 * q2 - w02 * q1
        a01 = w02 * q0 - w00 * q2
        a02 = w00 * q1 - w01 * q0
        a10 = w11 * q2 - w12 * q1
        a11 = w12 * q0 - w01 * q2
        a12 = w01 * q1 - w11 * q0
        a20 = w12 * q2 - w22 * q1
        a21 = w22 * q0 - w02 * q2
        a22 = w02 * q1 - w12 * q0
        H[0, 0] += w00
        H[0, 1] += w01
        H[0, 2] += w02
        H[1, 1] += w11
        H[1, 2] += w12
        H[2, 2] += w22
        H[0, 3] -= a00
        H[0, 4] -= a01
        H[0, 5] -= a02
        H[1, 3] -= a10
        H[1, 4] -= a11
        H[1, 5] -= a12
        H[2, 3] -= a20
        H[2, 4] -= a21
        H[2, 5] -= a22
        # Q^T A = -Q A, rows of -Q: (0, q2, -q1), (-q2, 0, q0), (q1, -q0, 0).
        H[3, 3] += q2 * a10 - q1 * a20
        H[3, 4] += q2 * a11 - q1 * a21
        H[3, 5] += q2 * a12 - q1 * a22
        H[4, 4] += q0 * a21 - q2 * a01
        H[4, 5] += q0 * a22 - q2 * a02
        H[5, 5] += q1 * a02 - q0 * a12
        wr0 = w * lr0
        wr1 = w * lr1
        wr2 = w * lr2
        g[0] -= wr0
        g[1] -= wr1
        g[2] -= wr2
        # Q^T (W r) = (W r) x q.
        g[3] += wr1 * q2 - wr2 * q1
        g[4] += wr2 * q0 - wr0 * q2
        g[5] += wr0 * q1 - wr1 * q0
    _mirror_upper(H)
    return H, g, cost, used


# --------------------------------------------------------------------------- solver


@njit(cache=True)
def condition_number(H):
    """``max / min`` eigenvalue of the symmetric H; inf if singular, indefinite or non-finite."""
    for a in range(H.shape[0]):
        for b in range(H.shape[1]):
            if not np.isfinite(H[a, b]):
                return np.inf
    eig = np.linalg.eigvalsh(H)
    if eig[0] <= 0.0:
        return np.inf
    return eig[-1] / eig[0]


@njit(cache=True)
def solve_symmetric(A, b):
    """``x = A^+ b`` by eigendecomposition, dropping eigenvalues near zero.

    Directions with eigenvalue below ``1e-12`` of the largest get no step, so a
    degenerate problem moves only where it is constrained instead of blowing up.
    """
    eig, vec = np.linalg.eigh(A)
    x = np.zeros(A.shape[0])
    floor = _RELATIVE_EIGEN_FLOOR * max(eig[-1], 0.0)
    for i in range(eig.shape[0]):
        if eig[i] > floor and eig[i] > 0.0:
            x += (vec[:, i] @ b / eig[i]) * vec[:, i]
    return x


@njit(cache=True)
def _all_finite(a):
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


class SolverSettings(NamedTuple):
    """How :func:`solve_pose` runs, as one argument (Numba takes a named tuple): the residuals' ``eps``,
    the robust kernel and its scale, Gauss-Newton or Levenberg-Marquardt (``solver_code``), the linear
    solves allowed, the convergence tolerances (rad, m), the fewest finite correspondences, and the cost
    growth that counts as divergence. :func:`solver_settings` builds one with the field types fixed."""

    eps: float
    robust_code: int
    robust_scale: float
    solver_code: int
    max_iterations: int
    rotation_tolerance: float
    translation_tolerance: float
    min_associations: int
    divergence_factor: float


def solver_settings(eps, robust_code, robust_scale, solver_code, max_iterations, rotation_tolerance,
                    translation_tolerance, min_associations, divergence_factor) -> SolverSettings:
    """:class:`SolverSettings` with floats as floats and integers as integers, so every caller shares one
    compiled solver."""
    return SolverSettings(float(eps), int(robust_code), float(robust_scale), int(solver_code), int(max_iterations),
                          float(rotation_tolerance), float(translation_tolerance), int(min_associations),
                          float(divergence_factor))


@njit(cache=True)
def solve_pose(
    initial_pose,
    source_points,
    target_points,
    target_vectors,
    source_normals,
    residual_types,
    settings,
):
    """Minimise ``sum rho(|p_i - X p_j|_Lambda)`` over ``X`` for fixed correspondences, as ``settings``
    (:class:`SolverSettings`) say.

    Row k of the (N,3) ``source_points``/``target_points``/``target_vectors``/
    ``source_normals`` and the (N,) ``residual_types`` describe correspondence k
    (see :func:`weight_matrices`). Gauss-Newton (``solver_code`` 0) takes every
    step; Levenberg-Marquardt (1) damps ``H + lambda diag(H)`` and keeps only
    steps that do not raise the cost. Iteration stops once an accepted step has
    ``|phi| < rotation_tolerance`` (rad) and ``|rho| < translation_tolerance`` (m).

    Returns ``(pose, status, iterations, cost, condition)``: ``cost`` and the
    ``condition`` number of H are at the returned pose; ``iterations`` counts
    linear solves. ``status`` is STATUS_CONVERGED or STATUS_MAX_ITERATIONS on
    success. With fewer than ``min_associations`` finite correspondences it is
    STATUS_TOO_FEW_ASSOCIATIONS, and STATUS_DIVERGED when the pose or cost
    turns non-finite or the cost exceeds ``divergence_factor`` times its initial
    value; both rejections return the initial pose. Levenberg-Marquardt starts
    from a fresh damping; :func:`solve_pose_damped` carries it across calls.
    """
    pose, status, iterations, cost, condition, _, _ = solve_pose_damped(
        initial_pose, source_points, target_points, target_vectors, source_normals, residual_types, settings,
        LM_INITIAL_DAMPING,
    )
    return pose, status, iterations, cost, condition


@njit(cache=True)
def solve_pose_damped(
    initial_pose,
    source_points,
    target_points,
    target_vectors,
    source_normals,
    residual_types,
    settings,
    damping,
):
    """:func:`solve_pose` from a given Levenberg-Marquardt ``damping``, for a caller
    that re-associates between calls and keeps the damping across its rounds.

    Returns ``(pose, status, iterations, cost, condition, damping, accepted)``:
    the damping to start the next call from, and how many steps were taken.
    A rejected step is never read as convergence; STATUS_CONVERGED with no
    accepted step means no downhill step is left at any damping.
    """
    eps, robust_code, robust_scale = settings.eps, settings.robust_code, settings.robust_scale
    solver_code, min_associations = settings.solver_code, settings.min_associations
    pose = initial_pose.copy()
    H, g, cost, used = linearize(
        pose, source_points, target_points, target_vectors, source_normals,
        residual_types, eps, robust_code, robust_scale,
    )
    if used < min_associations or used == 0:
        return pose, STATUS_TOO_FEW_ASSOCIATIONS, 0, cost, condition_number(H), damping, 0
    if not (np.isfinite(cost) and _all_finite(H) and _all_finite(g) and _all_finite(pose)):
        return pose, STATUS_DIVERGED, 0, cost, np.inf, damping, 0
    initial_cost = cost
    status = STATUS_MAX_ITERATIONS
    iterations = 0
    accepted = 0
    for _ in range(settings.max_iterations):
        iterations += 1
        A = H.copy()
        if solver_code == LEVENBERG_MARQUARDT:
            for a in range(6):
                A[a, a] += damping * H[a, a]
        delta = -solve_symmetric(A, g)
        candidate = se3_exp(delta) @ pose
        H_new, g_new, cost_new, used_new = linearize(
            candidate, source_points, target_points, target_vectors, source_normals,
            residual_types, eps, robust_code, robust_scale,
        )
        finite = (
            np.isfinite(cost_new) and _all_finite(candidate)
            and _all_finite(H_new) and _all_finite(g_new)
        )
        if solver_code == LEVENBERG_MARQUARDT and not (finite and cost_new <= cost):
            # Rejected: damp harder and retry from the same pose.
            damping *= 10.0
            if damping > _LM_MAX_LAMBDA:
                status = STATUS_CONVERGED  # no downhill step left at any damping
                break
            continue
        # The floor keeps an already perfect alignment (cost 0) from reading as divergence.
        exploded = cost_new > settings.divergence_factor * max(initial_cost, 1e-9)
        if not finite or used_new < min_associations or exploded:
            return initial_pose.copy(), STATUS_DIVERGED, iterations, cost_new, np.inf, damping, accepted
        pose = candidate
        H = H_new
        g = g_new
        cost = cost_new
        accepted += 1
        if solver_code == LEVENBERG_MARQUARDT:
            damping = max(damping * 0.1, 1e-12)
        rotation_step = np.sqrt(delta[3] ** 2 + delta[4] ** 2 + delta[5] ** 2)
        translation_step = np.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2)
        if rotation_step < settings.rotation_tolerance and translation_step < settings.translation_tolerance:
            status = STATUS_CONVERGED
            break
    return pose, status, iterations, cost, condition_number(H), damping, accepted
