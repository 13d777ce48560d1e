"""The BLAS-free linear algebra: numpy's answers, and the same bits whatever BLAS kernel runs."""

import numpy as np
import pytest

from tmskills.cell import linalg


@pytest.mark.parametrize("n", [1, 3, 6])
def test_cholesky_solve_matches_numpy_on_random_spd_matrices(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        M = rng.normal(size=(n, n + 2))
        A = M @ M.T + 1e-3 * np.eye(n)
        b = rng.normal(size=n)
        L, x = A.copy(), np.zeros(n)
        linalg.cholesky_solve(L, b, x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
        # It leaves the factor in the lower triangle: L L^T = A.
        low = np.tril(L)
        np.testing.assert_allclose(low @ low.T, A, rtol=1e-12, atol=1e-12)


def test_products_and_solves_match_numpy_in_every_shape_the_code_uses():
    rng = np.random.default_rng(0)
    stack, rot, v = rng.normal(size=(5, 4, 3)), rng.normal(size=(3, 3)), rng.normal(size=3)
    for a, b in ((stack, rot), (v, rot), (rot, v), (stack, v), (rot.T, rot)):
        np.testing.assert_allclose(linalg.matmul(a, b), a @ b, rtol=1e-13, atol=1e-15)
    assert np.isclose(linalg.matmul(v, v), v @ v) and np.isclose(linalg.norm(v), np.linalg.norm(v))
    M = rng.normal(size=(7, 6, 8))
    spd = M @ np.swapaxes(M, 1, 2) + 1e-4 * np.eye(6)
    b, many = rng.normal(size=(7, 6)), rng.normal(size=(6, 7))
    np.testing.assert_allclose(
        linalg.solve_spd(spd, b), np.linalg.solve(spd, b[..., None])[..., 0], rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(linalg.solve_spd(spd[0], many), np.linalg.solve(spd[0], many), rtol=1e-9, atol=1e-12)


def test_symmetric_eigen_finds_a_planes_normal_as_the_svd_does():
    # The plane fit's use: the smallest eigenvector of a flat cloud's scatter is its normal.
    rng = np.random.default_rng(1)
    cloud = rng.normal(size=(2000, 3)) * [0.2, 0.1, 1e-3]
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.3), -np.sin(0.3)], [0.0, np.sin(0.3), np.cos(0.3)]])
    cloud = cloud @ tilt.T
    centred = cloud - cloud.mean(axis=0)
    values, vectors = linalg.symmetric_eigen(linalg.matmul(centred.T, centred))
    svd_normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    assert np.all(np.diff(values) > 0)
    np.testing.assert_allclose(abs(vectors[:, 0] @ svd_normal), 1.0, atol=1e-12)
    np.testing.assert_allclose(vectors.T @ vectors, np.eye(3), atol=1e-14)
