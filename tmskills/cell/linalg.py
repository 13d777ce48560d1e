"""Small linear algebra that gives the same bits on every x86-64 CPU.

numpy hands ``@``, ``np.dot``, ``np.linalg.norm`` of a whole vector and ``np.linalg`` (solve,
svd, eigh) to OpenBLAS and LAPACK, which pick their kernels for the CPU they find at run time
(Haswell, SkylakeX, SandyBridge, ...) and split large products over threads: the kernels add
in different orders and fuse multiply-adds or not, so the last bits of a plan, of an IK
solution and then of a whole rollout differed from machine to machine (``OPENBLAS_CORETYPE``
shows it on one machine: see ``docs/reproducibility.md``).

Here a product is an elementwise numpy product summed over a contiguous last axis (numpy's
pairwise sum: the same code, in the same order, on every CPU), and the solvers are small
numba loops compiled without ``fastmath`` (LLVM may then neither reorder nor fuse their
arithmetic, whatever CPU it compiles for). Every result depends only on IEEE-754 additions,
multiplications, divisions and square roots, which every x86-64 CPU rounds alike. Meant for
the small matrices of planning, IK and references; ``np.linalg.norm(x, axis=...)`` needs no
replacement (it does not call BLAS).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def dot(a, b):
    """Dot products along the last axis (``a @ b`` for two vectors; broadcasts)."""
    return (np.asarray(a, dtype=float) * np.asarray(b, dtype=float)).sum(axis=-1)


def norm(v):
    """Euclidean norm along the last axis."""
    return np.sqrt(dot(v, v))


def matmul(a, b) -> np.ndarray:
    """``a @ b`` for small matrices and stacks of them, 1-D operands as numpy treats them.

    Builds the (..., n, m, k) products, so keep n * m * k small (a point cloud times a 3 x 3
    rotation is fine, a large matrix product is not).
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    row, column = a.ndim == 1, b.ndim == 1
    a = a[None, :] if row else a
    b = b[:, None] if column else b
    b_t = np.ascontiguousarray(np.swapaxes(b, -1, -2))  # k last and contiguous in both factors
    out = dot(np.ascontiguousarray(a)[..., :, None, :], b_t[..., None, :, :])
    out = out[..., 0, :] if row else out
    return out[..., 0] if column else out


@njit(cache=True)
def cholesky_factor(A):
    """Overwrite the lower triangle of a symmetric positive-definite ``A`` with L (A = L L^T)."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        A[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]


@njit(cache=True)
def cholesky_substitute(L, b, x):
    """Solve ``L L^T x = b`` with L from :func:`cholesky_factor` (forward, then back substitution)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(cache=True)
def cholesky_solve(A, b, x):
    """Solve ``A x = b`` for a small symmetric positive-definite A (overwrites A with L)."""
    cholesky_factor(A)
    cholesky_substitute(A, b, x)


@njit(cache=True)
def _solve_spd_stack(A, B, X):
    """X[m, c] solves A[m] x = B[m, c] for every matrix m and right-hand side c (A overwritten)."""
    for m in range(A.shape[0]):
        cholesky_factor(A[m])
        for c in range(B.shape[1]):
            cholesky_substitute(A[m], B[m, c], X[m, c])


def solve_spd(a, b) -> np.ndarray:
    """Solve ``a x = b`` for symmetric positive-definite ``a`` (..., n, n) by Cholesky.

    ``b`` is (..., n) (one right-hand side per matrix) or (..., n, k), as for ``np.linalg.solve``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    vector = b.ndim == a.ndim - 1
    b = b[..., None] if vector else b
    n, k = a.shape[-1], b.shape[-1]
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    A = np.array(np.broadcast_to(a, batch + (n, n)), dtype=float).reshape(-1, n, n)
    B = np.ascontiguousarray(np.swapaxes(np.broadcast_to(b, batch + (n, k)), -1, -2)).reshape(-1, k, n)
    X = np.empty_like(B)
    _solve_spd_stack(A, B, X)
    x = np.swapaxes(X.reshape(batch + (k, n)), -1, -2)
    return np.ascontiguousarray(x[..., 0] if vector else x)


@njit(cache=True)
def _jacobi_eigen(S):
    """Cyclic Jacobi rotations: (eigenvalues, eigenvectors as columns), unsorted."""
    n = S.shape[0]
    A = S.copy()
    V = np.eye(n)
    for sweep in range(50):  # a 3 x 3 matrix converges in about 5
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += abs(A[p, q])
        if off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                g = 100.0 * abs(apq)
                # Past the first sweeps, an element below both diagonal ones' last bit is 0.
                if sweep > 3 and abs(A[p, p]) + g == abs(A[p, p]) and abs(A[q, q]) + g == abs(A[q, q]):
                    A[p, q] = 0.0
                    A[q, p] = 0.0
                    continue
                theta = 0.5 * (A[q, q] - A[p, p]) / apq
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # A J
                    akp, akq = A[k, p], A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(n):  # J^T (A J)
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                A[p, q] = 0.0  # what the rotation was chosen for
                A[q, p] = 0.0
                for k in range(n):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    values = np.empty(n)
    for i in range(n):
        values[i] = A[i, i]
    return values, V


def symmetric_eigen(s) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and unit eigenvectors (columns) of a small symmetric matrix,
    as ``np.linalg.eigh`` returns them (an eigenvector's sign is arbitrary)."""
    values, vectors = _jacobi_eigen(np.array(s, dtype=float))
    order = np.argsort(values, kind="stable")
    vectors = vectors[:, order]
    return values[order], vectors / norm(vectors.T)
