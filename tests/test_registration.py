"""Registration kernels against slow numpy formulas, finite differences and known poses."""

from __future__ import annotations

import numpy as np
import pytest

from lo_core import registration as reg
from lo_core.neighbours import build_voxel_index, nearest_neighbour
from lo_core.se3 import rotation_angle, se3_exp, se3_inverse, transform_points

ALL_RESIDUALS = list(reg.RESIDUAL_CODES)
ALL_ROBUST = list(reg.ROBUST_CODES)
R_DEPENDENT = {"plane_to_plane", "pseudo_plane_to_plane"}


# --------------------------------------------------------------------------- slow references


def ref_residual(pose, source_point, target_point):
    return target_point - (pose[:3, :3] @ source_point + pose[:3, 3])


def ref_weight(name, pose, target_vector, source_normal, eps):
    """The paper's Sec. III-D weights, written as printed."""
    I = np.eye(3)
    d = target_vector
    m = pose[:3, :3] @ source_normal
    return {
        "point_to_point": I,
        "point_to_line": I - np.outer(d, d),
        "point_to_plane": np.outer(d, d),
        "pseudo_point_to_plane": (1 - eps) * np.outer(d, d) + eps * I,
        "plane_to_plane": np.outer(d, d) + np.outer(m, m),
        "pseudo_plane_to_plane": (1 - eps) * (np.outer(d, d) + np.outer(m, m)) + 2 * eps * I,
    }[name]


def ref_loss(name, s, c):
    return {
        "none": 0.5 * s**2,
        "huber": np.where(s <= c, 0.5 * s**2, c * (s - 0.5 * c)),
        "cauchy": 0.5 * c**2 * np.log1p((s / c) ** 2),
        "geman_mcclure": 0.5 * s**2 / (1 + (s / c) ** 2),
    }[name]


def ref_irls_weight(name, s, c):
    return {
        "none": np.ones_like(s),
        "huber": np.where(s <= c, 1.0, c / np.maximum(s, 1e-300)),
        "cauchy": 1 / (1 + (s / c) ** 2),
        "geman_mcclure": 1 / (1 + (s / c) ** 2) ** 2,
    }[name]


def ref_normal_equations(residuals, weights, jacobians, robust, c):
    H = np.zeros((6, 6))
    g = np.zeros(6)
    cost = 0.0
    for r, L, J in zip(residuals, weights, jacobians):
        s = np.sqrt(r @ L @ r)
        w = ref_irls_weight(robust, np.array(s), c)
        H += w * J.T @ L @ J
        g += w * J.T @ L @ r
        cost += ref_loss(robust, np.array(s), c)
    return H, g, cost


def unit_rows(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def random_problem(rng, n=40):
    pose = se3_exp(np.r_[rng.normal(0, 1.0, 3), rng.normal(0, 0.4, 3)])
    source = rng.normal(0, 5.0, (n, 3))
    target = transform_points(pose, source) + rng.normal(0, 0.3, (n, 3))
    return pose, source, target, unit_rows(rng, n), unit_rows(rng, n)


def codes(name, n):
    return np.full(n, reg.RESIDUAL_CODES[name], dtype=np.int64)


# --------------------------------------------------------------------------- kernels vs numpy


@pytest.mark.parametrize("name", ALL_RESIDUALS)
def test_residuals_weights_and_jacobians_match_numpy(name):
    rng = np.random.default_rng(1)
    pose, source, target, tvec, snrm = random_problem(rng)
    eps = 0.3
    residuals = reg.point_residuals(pose, source, target)
    weights = reg.weight_matrices(codes(name, len(source)), pose, tvec, snrm, eps)
    jacobians = reg.residual_jacobians(pose, source)
    for k in range(len(source)):
        np.testing.assert_allclose(residuals[k], ref_residual(pose, source[k], target[k]), atol=1e-12)
        np.testing.assert_allclose(weights[k], ref_weight(name, pose, tvec[k], snrm[k], eps), atol=1e-14)
        q = pose[:3, :3] @ source[k] + pose[:3, 3]
        hat_q = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
        np.testing.assert_allclose(jacobians[k], np.hstack([-np.eye(3), hat_q]), atol=1e-12)


@pytest.mark.parametrize("name", ALL_RESIDUALS)
def test_jacobian_matches_central_differences_of_left_perturbation(name):
    """d/d delta of p_i - exp(delta) X p_j at delta = 0, for every residual type.

    The residual is the same for all types; the weight only enters H and g.
    """
    rng = np.random.default_rng(2)
    pose, source, target, tvec, snrm = random_problem(rng, n=10)
    jacobians = reg.residual_jacobians(pose, source)
    h = 1e-6
    for b in range(6):
        step = np.zeros(6)
        step[b] = h
        plus = reg.point_residuals(se3_exp(step) @ pose, source, target)
        minus = reg.point_residuals(se3_exp(-step) @ pose, source, target)
        np.testing.assert_allclose(jacobians[:, :, b], (plus - minus) / (2 * h), atol=1e-6)


@pytest.mark.parametrize("robust", ALL_ROBUST)
@pytest.mark.parametrize("name", ALL_RESIDUALS)
def test_gradient_is_the_derivative_of_the_robust_cost(name, robust):
    """g = d cost / d delta, with Lambda frozen at X for the plane-to-plane types.

    Freezing dLambda/dR is the Gauss-Newton approximation documented in the module.
    """
    rng = np.random.default_rng(3)
    pose, source, target, tvec, snrm = random_problem(rng, n=25)
    n = len(source)
    eps, c = 0.2, 1.5
    types = codes(name, n)
    H, g, cost, used = reg.linearize(
        pose, source, target, tvec, snrm, types, eps, reg.ROBUST_CODES[robust], c
    )
    assert used == n
    frozen = reg.weight_matrices(types, pose, tvec, snrm, eps)

    def cost_at(delta):
        r = reg.point_residuals(se3_exp(delta) @ pose, source, target)
        s = np.sqrt(np.einsum("ka,kab,kb->k", r, frozen, r))
        return ref_loss(robust, s, c).sum()

    h = 1e-6
    numeric = np.array([(cost_at(h * e) - cost_at(-h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(g, numeric, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(cost, cost_at(np.zeros(6)), rtol=1e-12)


@pytest.mark.parametrize("robust", ALL_ROBUST)
@pytest.mark.parametrize("name", ALL_RESIDUALS)
def test_fused_linearize_equals_kernels_and_numpy(name, robust):
    rng = np.random.default_rng(4)
    pose, source, target, tvec, snrm = random_problem(rng)
    types = codes(name, len(source))
    code = reg.ROBUST_CODES[robust]
    residuals = reg.point_residuals(pose, source, target)
    weights = reg.weight_matrices(types, pose, tvec, snrm, 0.4)
    jacobians = reg.residual_jacobians(pose, source)
    H, g, cost, used = reg.accumulate_normal_equations(residuals, weights, jacobians, code, 1.0)
    H_ref, g_ref, cost_ref = ref_normal_equations(residuals, weights, jacobians, robust, 1.0)
    np.testing.assert_allclose(H, H_ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(cost, cost_ref, rtol=1e-10)
    np.testing.assert_array_equal(H, H.T)
    fused = reg.linearize(pose, source, target, tvec, snrm, types, 0.4, code, 1.0)
    np.testing.assert_allclose(fused[0], H, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(fused[1], g, rtol=1e-12, atol=1e-10)
    assert fused[2] == pytest.approx(cost, rel=1e-12) and fused[3] == used == len(source)


@pytest.mark.parametrize("robust", ALL_ROBUST)
def test_robust_losses_and_weights_match_formulas(robust):
    code = reg.ROBUST_CODES[robust]
    for c in (0.5, 1.0, 3.0):
        s = np.r_[0.0, np.geomspace(1e-4, 100.0, 200), c]
        loss = np.array([reg.robust_loss(code, v, c) for v in s])
        weight = np.array([reg.robust_weight(code, v, c) for v in s])
        np.testing.assert_allclose(loss, ref_loss(robust, s, c), rtol=1e-13)
        np.testing.assert_allclose(weight, ref_irls_weight(robust, s, c), rtol=1e-13)
        # IRLS weight is rho'(s) / s.
        h = 1e-6 * np.maximum(s[1:], 1.0)
        numeric = (ref_loss(robust, s[1:] + h, c) - ref_loss(robust, s[1:] - h, c)) / (2 * h)
        np.testing.assert_allclose(weight[1:] * s[1:], numeric, rtol=1e-5, atol=1e-9)
    assert reg.robust_weight(code, 0.0, 1.0) == 1.0


def test_pseudo_weights_reduce_exactly_to_their_limits():
    rng = np.random.default_rng(5)
    pose, source, target, tvec, snrm = random_problem(rng, n=200)
    n = len(source)

    def normal_equations(name, eps, robust="huber"):
        return reg.linearize(
            pose, source, target, tvec, snrm, codes(name, n), eps, reg.ROBUST_CODES[robust], 1.0
        )

    for a, b in [
        (normal_equations("pseudo_point_to_plane", 0.0), normal_equations("point_to_plane", 0.7)),
        (normal_equations("pseudo_point_to_plane", 1.0), normal_equations("point_to_point", 0.7)),
        (normal_equations("pseudo_plane_to_plane", 0.0), normal_equations("plane_to_plane", 0.7)),
    ]:
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        assert a[2] == b[2]
    # eps = 1 pseudo-plane-to-plane is 2 I: twice point-to-point without a robust loss.
    twice = normal_equations("pseudo_plane_to_plane", 1.0, "none")
    once = normal_equations("point_to_point", 0.0, "none")
    np.testing.assert_array_equal(twice[0], 2 * once[0])
    np.testing.assert_array_equal(twice[1], 2 * once[1])


def test_codes_and_names():
    assert reg.registration_codes() == (reg.POINT_TO_PLANE, reg.ROBUST_HUBER, reg.GAUSS_NEWTON)
    assert reg.registration_codes("pseudo_plane_to_plane", "geman_mcclure", "levenberg_marquardt") == (
        5,
        3,
        1,
    )
    assert len(set(reg.RESIDUAL_CODES.values())) == 6
    with pytest.raises(ValueError, match="residual"):
        reg.registration_codes("plane_to_point")
    with pytest.raises(ValueError, match="solver"):
        reg.registration_codes(solver="newton")


def test_condition_number_and_pseudo_inverse_solve():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(6, 6))
    H = A @ A.T + 0.1 * np.eye(6)
    eig = np.linalg.eigvalsh(H)
    assert reg.condition_number(H) == pytest.approx(eig[-1] / eig[0], rel=1e-10)
    b = rng.normal(size=6)
    np.testing.assert_allclose(reg.solve_symmetric(H, b), np.linalg.solve(H, b), rtol=1e-9)
    # Rank 3: the solve equals the pseudo-inverse, i.e. no step along the null space.
    B = rng.normal(size=(6, 3))
    singular = B @ B.T
    np.testing.assert_allclose(
        reg.solve_symmetric(singular, b), np.linalg.pinv(singular, rcond=1e-10) @ b, rtol=1e-7
    )
    assert reg.condition_number(singular) > 1e10
    assert reg.condition_number(np.full((6, 6), np.nan)) == np.inf


# --------------------------------------------------------------------------- synthetic scenes

TRUE_POSE = se3_exp(np.r_[0.2, -0.15, 0.17, np.deg2rad([1.5, -1.0, 2.2])])  # ~0.30 m, ~2.8 deg


def box_on_ground(rng, n_per_face=600):
    """Ground plus three faces of a box corner: points and their exact normals."""
    u = rng.uniform(0.0, 1.0, (4, 2 * n_per_face, 2))
    faces = [
        (np.c_[12 * u[0, :, 0] - 6, 12 * u[0, :, 1] - 6, np.zeros(2 * n_per_face)], [0, 0, 1]),
        (np.c_[np.ones(n_per_face), 1 + 3 * u[1, :n_per_face, 0], 2.5 * u[1, :n_per_face, 1]], [-1, 0, 0]),
        (np.c_[1 + 3 * u[2, :n_per_face, 0], np.ones(n_per_face), 2.5 * u[2, :n_per_face, 1]], [0, -1, 0]),
        (np.c_[1 + 3 * u[3, :n_per_face, 0], 1 + 3 * u[3, :n_per_face, 1], np.full(n_per_face, 2.5)], [0, 0, 1]),
    ]
    points = np.concatenate([p for p, _ in faces])
    normals = np.concatenate([np.tile(np.array(n, float), (len(p), 1)) for p, n in faces])
    return points, normals


def skew_lines(rng, n_per_line=300):
    """Six mutually skew lines a few metres apart: points and exact directions."""
    anchors = np.array([[0, 2, 0], [0, -3, 2], [3, 0, 1], [-2, 0, -1], [1, 4, 0], [-4, -1, 0]], float)
    directions = np.array([[1, 0, 0], [1, 0.3, 0], [0, 1, 0], [0.2, 1, 0.1], [0, 0, 1], [0.3, 0, 1]])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    t = rng.uniform(-4.0, 4.0, (len(anchors), n_per_line))
    points = (anchors[:, None, :] + t[:, :, None] * directions[:, None, :]).reshape(-1, 3)
    return points, np.repeat(directions, n_per_line, axis=0)


def to_source_frame(points, vectors):
    """Express scene points seen from the source pose: p_j = X^-1 p."""
    inverse = se3_inverse(TRUE_POSE)
    return transform_points(inverse, points), vectors @ inverse[:3, :3].T


def register_by_rounds(target, target_vectors, source, source_normals, name, solver, rounds, eps=0.0):
    """The outer loop the solver expects: match by nearest neighbour, solve, repeat."""
    code, robust, solver_code = reg.registration_codes(name, "huber", solver)
    index = build_voxel_index(target, 0.5)
    pose = np.eye(4)
    for _ in range(rounds):
        idx, _ = nearest_neighbour(*index, 0.5, transform_points(pose, source), 2.0)
        ok = idx >= 0
        pose, status, iterations, cost, condition = reg.solve_pose(
            pose, source[ok], target[idx[ok]], target_vectors[idx[ok]], source_normals[ok],
            np.full(ok.sum(), code, dtype=np.int64),
            reg.solver_settings(eps, robust, 1.0, solver_code, 20, 1e-3, 1e-2, 100, 1e3),
        )
        assert status in (reg.STATUS_CONVERGED, reg.STATUS_MAX_ITERATIONS)
        assert 1 <= iterations <= 20 and np.isfinite(cost) and condition < 1e6
    return pose


def pose_error(pose):
    err = se3_inverse(TRUE_POSE) @ pose
    return np.linalg.norm(err[:3, 3]), np.rad2deg(rotation_angle(err[:3, :3]))


@pytest.mark.parametrize("solver", ["gauss_newton", "levenberg_marquardt"])
@pytest.mark.parametrize(
    ("name", "eps"),
    [
        ("point_to_plane", 0.0),
        ("pseudo_point_to_plane", 0.01),
        ("plane_to_plane", 0.0),
        ("pseudo_plane_to_plane", 0.01),
    ],
)
def test_planar_residuals_recover_the_pose(name, eps, solver):
    """Independently sampled source and target: only the surfaces agree."""
    rng = np.random.default_rng(10)
    target, target_normals = box_on_ground(rng)
    source, source_normals = to_source_frame(*box_on_ground(rng))
    pose = register_by_rounds(target, target_normals, source, source_normals, name, solver, 10, eps)
    translation_error, rotation_error = pose_error(pose)
    assert translation_error < 0.01 and rotation_error < 0.1


@pytest.mark.parametrize("solver", ["gauss_newton", "levenberg_marquardt"])
def test_point_to_line_recovers_the_pose(solver):
    rng = np.random.default_rng(11)
    target, directions = skew_lines(rng)
    source, _ = to_source_frame(*skew_lines(rng))
    unused_normals = np.zeros_like(source)
    pose = register_by_rounds(target, directions, source, unused_normals, "point_to_line", solver, 10)
    translation_error, rotation_error = pose_error(pose)
    assert translation_error < 0.01 and rotation_error < 0.1


def test_planar_and_edge_correspondences_solve_together():
    """The paper's base case: one solve over point-to-plane and point-to-line pairs."""
    rng = np.random.default_rng(13)
    planes, normals = box_on_ground(rng, n_per_face=300)
    lines, directions = skew_lines(rng, n_per_line=100)
    source_planes, _ = to_source_frame(*box_on_ground(rng, n_per_face=300))
    source_lines, _ = to_source_frame(*skew_lines(rng, n_per_line=100))
    plane_index = build_voxel_index(planes, 0.5)
    line_index = build_voxel_index(lines, 0.5)
    pose = np.eye(4)
    for _ in range(8):
        # Edges match edges and planes match planes, as in LOAM.
        plane_idx, _ = nearest_neighbour(*plane_index, 0.5, transform_points(pose, source_planes), 2.0)
        line_idx, _ = nearest_neighbour(*line_index, 0.5, transform_points(pose, source_lines), 2.0)
        p_ok, l_ok = plane_idx >= 0, line_idx >= 0
        source = np.concatenate([source_planes[p_ok], source_lines[l_ok]])
        target = np.concatenate([planes[plane_idx[p_ok]], lines[line_idx[l_ok]]])
        vectors = np.concatenate([normals[plane_idx[p_ok]], directions[line_idx[l_ok]]])
        types = np.r_[codes("point_to_plane", p_ok.sum()), codes("point_to_line", l_ok.sum())]
        pose, status, *_ = reg.solve_pose(
            pose, source, target, vectors, np.zeros_like(source), types,
            reg.solver_settings(0.0, reg.ROBUST_HUBER, 1.0, reg.GAUSS_NEWTON, 20, 1e-3, 1e-2, 100, 1e3),
        )
        assert status in (reg.STATUS_CONVERGED, reg.STATUS_MAX_ITERATIONS)
    translation_error, rotation_error = pose_error(pose)
    assert translation_error < 0.01 and rotation_error < 0.1


def test_unknown_residual_code_is_skipped():
    rng = np.random.default_rng(14)
    pose, source, target, tvec, snrm = random_problem(rng, n=20)
    types = codes("point_to_plane", 20)
    types[:5] = 99
    weights = reg.weight_matrices(types, pose, tvec, snrm, 0.0)
    assert np.isnan(weights[:5]).all() and np.isfinite(weights[5:]).all()
    H, g, cost, used = reg.linearize(pose, source, target, tvec, snrm, types, 0.0, reg.ROBUST_NONE, 1.0)
    H_rest, g_rest, cost_rest, _ = reg.linearize(
        pose, source[5:], target[5:], tvec[5:], snrm[5:], types[5:], 0.0, reg.ROBUST_NONE, 1.0
    )
    assert used == 15
    np.testing.assert_array_equal(H, H_rest)
    np.testing.assert_array_equal(g, g_rest)


def test_point_to_point_recovers_the_pose():
    """Point-to-point needs the same samples in both clouds to converge exactly;
    with independent samples nearest-neighbour pairs drag it toward zero motion
    (the flat-ground pitfall), so there it only has to improve on the start."""
    rng = np.random.default_rng(12)
    target, normals = box_on_ground(rng)
    source, source_normals = to_source_frame(target, normals)
    pose = register_by_rounds(target, normals, source, source_normals, "point_to_point", "gauss_newton", 20)
    translation_error, rotation_error = pose_error(pose)
    assert translation_error < 0.01 and rotation_error < 0.1

    independent, independent_normals = to_source_frame(*box_on_ground(rng))
    pose = register_by_rounds(target, normals, independent, independent_normals, "point_to_point", "gauss_newton", 10)
    start_translation, start_rotation = pose_error(np.eye(4))
    translation_error, rotation_error = pose_error(pose)
    assert translation_error < 0.7 * start_translation and rotation_error < 0.9 * start_rotation


# --------------------------------------------------------------------------- rejection and degeneracy


def exact_pairs(rng, n, name="point_to_plane"):
    """Correspondences that fit TRUE_POSE exactly, for the solver-only tests."""
    target, normals = box_on_ground(rng, n_per_face=n // 5)
    source, source_normals = to_source_frame(target, normals)
    return source, target, normals, source_normals, codes(name, len(source))


def solve(source, target, normals, source_normals, types, initial=None, solver=reg.GAUSS_NEWTON,
          min_associations=100, divergence_factor=1e3, max_iterations=20):
    initial = np.eye(4) if initial is None else initial
    return reg.solve_pose(
        initial, source, target, normals, source_normals, types,
        reg.solver_settings(0.0, reg.ROBUST_HUBER, 1.0, solver, max_iterations, 1e-3, 1e-2, min_associations,
                            divergence_factor),
    )


@pytest.mark.parametrize("solver", [reg.GAUSS_NEWTON, reg.LEVENBERG_MARQUARDT])
def test_exact_correspondences_converge(solver):
    rng = np.random.default_rng(20)
    pairs = exact_pairs(rng, 1000)
    pose, status, iterations, cost, condition = solve(*pairs, solver=solver)
    assert status == reg.STATUS_CONVERGED
    # Stopping on a step below 1e-2 m leaves only the (quadratically smaller) next step.
    assert pose_error(pose)[0] < 1e-5 and cost < 1e-9 and condition < 1e4
    # Starting at the answer converges at once and is not mistaken for divergence.
    pose, status, iterations, cost, condition = solve(*pairs, initial=TRUE_POSE, solver=solver)
    assert status == reg.STATUS_CONVERGED and iterations == 1
    # One iteration only: a re-associating caller's unit of work.
    _, status, iterations, _, _ = solve(*pairs, solver=solver, max_iterations=1)
    assert iterations == 1 and status in (reg.STATUS_CONVERGED, reg.STATUS_MAX_ITERATIONS)


def test_single_plane_is_degenerate_but_harmless():
    rng = np.random.default_rng(21)
    ground = np.c_[rng.uniform(-10, 10, (500, 2)), np.zeros(500)]
    normals = np.tile([0.0, 0.0, 1.0], (500, 1))
    source, source_normals = to_source_frame(ground, normals)
    pose, status, _, _, condition = solve(source, ground, normals, source_normals, codes("point_to_plane", 500))
    assert condition > 1e10
    assert np.all(np.isfinite(pose))
    # What the plane does constrain (height, roll, pitch) is recovered.
    moved = transform_points(pose, source)
    np.testing.assert_allclose(moved[:, 2], 0.0, atol=1e-6)


def test_too_few_correspondences_are_rejected():
    rng = np.random.default_rng(22)
    pairs = exact_pairs(rng, 50)
    pose, status, iterations, _, _ = solve(*pairs, min_associations=100)
    assert status == reg.STATUS_TOO_FEW_ASSOCIATIONS and iterations == 0
    np.testing.assert_array_equal(pose, np.eye(4))
    empty = [np.empty((0, 3))] * 4 + [np.empty(0, dtype=np.int64)]
    assert solve(*empty, min_associations=0)[1] == reg.STATUS_TOO_FEW_ASSOCIATIONS


def test_nan_inputs_are_skipped_not_fatal():
    rng = np.random.default_rng(23)
    source, target, normals, source_normals, types = exact_pairs(rng, 1000)
    source = source.copy()
    source[::10] = np.nan
    normals = normals.copy()
    normals[5::10] = np.nan
    pose, status, _, cost, _ = solve(source, target, normals, source_normals, types)
    assert status == reg.STATUS_CONVERGED and np.isfinite(cost)
    assert pose_error(pose)[0] < 1e-6
    # Nothing usable left: rejected rather than crashing.
    source[:] = np.nan
    assert solve(source, target, normals, source_normals, types)[1] == reg.STATUS_TOO_FEW_ASSOCIATIONS
    # A NaN initial pose poisons every residual.
    pairs = exact_pairs(rng, 1000)
    nan_pose = np.full((4, 4), np.nan)
    pose, status, _, _, condition = solve(*pairs, initial=nan_pose)
    assert status == reg.STATUS_TOO_FEW_ASSOCIATIONS


def test_cost_explosion_is_reported_as_divergence():
    rng = np.random.default_rng(24)
    pairs = exact_pairs(rng, 1000, "point_to_point")
    start = se3_exp(np.r_[0.5, 0.0, 0.0, 0.0, 0.0, 0.3])
    # A divergence factor this small calls any remaining cost an explosion, which
    # exercises the rejection path deterministically.
    pose, status, iterations, cost, condition = solve(*pairs, initial=start, divergence_factor=1e-30)
    assert status == reg.STATUS_DIVERGED and iterations == 1 and condition == np.inf
    np.testing.assert_array_equal(pose, start)


def test_levenberg_marquardt_never_goes_uphill():
    rng = np.random.default_rng(25)
    source, target, normals, source_normals, types = exact_pairs(rng, 1000, "point_to_plane")
    start = se3_exp(np.r_[1.5, -1.0, 0.5, 0.4, -0.3, 2.5])  # far outside the basin
    args = (source, target, normals, source_normals, types, 0.0, reg.ROBUST_GEMAN_MCCLURE, 0.2)
    initial_cost = reg.linearize(start, *args)[2]
    for max_iterations in (1, 3, 20):
        pose, status, _, cost, _ = reg.solve_pose(
            start, *args[:5], reg.solver_settings(*args[5:], reg.LEVENBERG_MARQUARDT, max_iterations, 1e-3, 1e-2,
                                                  100, 1e3))
        assert status in (reg.STATUS_CONVERGED, reg.STATUS_MAX_ITERATIONS)
        assert cost <= initial_cost
        assert cost == pytest.approx(reg.linearize(pose, *args)[2], rel=1e-12)


def test_damping_carried_across_rounds_gets_past_a_rejected_step():
    """The matching loop calls the solver one round at a time. A rejected step leaves the
    pose where it was; with the damping reset every call the next round repeats the
    same rejected step forever, and the loop once read that zero step as convergence.
    Carried across calls, the damping grows until a downhill step exists."""
    rng = np.random.default_rng(25)
    source, target, normals, source_normals, types = exact_pairs(rng, 1000, "point_to_plane")
    args = (source, target, normals, source_normals, types, 0.0, reg.ROBUST_GEMAN_MCCLURE, 0.05)
    draw = np.random.default_rng(1)
    start = se3_exp(np.r_[draw.normal(size=3), 0.5 * draw.normal(size=3)])  # ~1 m and ~50 deg off
    initial_cost = reg.linearize(start, *args)[2]

    def one_round(pose, damping):
        settings = reg.solver_settings(*args[5:], reg.LEVENBERG_MARQUARDT, 1, 1e-3, 1e-2, 100, 1e3)
        return reg.solve_pose_damped(pose, *args[:5], settings, damping)

    pose, status, _, cost, _, damping, accepted = one_round(start, reg.LM_INITIAL_DAMPING)
    assert accepted == 0 and status == reg.STATUS_MAX_ITERATIONS  # rejected, and not called converged
    np.testing.assert_array_equal(pose, start)
    assert damping == pytest.approx(10 * reg.LM_INITIAL_DAMPING)
    for _ in range(30):  # fresh damping every round: stuck at the start
        pose, *_ = one_round(pose, reg.LM_INITIAL_DAMPING)
    np.testing.assert_array_equal(pose, start)
    pose, damping = start, reg.LM_INITIAL_DAMPING
    for _ in range(30):  # carried damping: down to the answer
        pose, status, _, cost, _, damping, accepted = one_round(pose, damping)
    assert cost < 1e-12 * initial_cost and pose_error(pose)[0] < 1e-6
