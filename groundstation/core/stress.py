"""Equilibrium stress matrices of affine formations (Zhang et al. 2024, Section 2, Lemmas 1-2).

A stress matrix ``Omega`` (n, n) of a nominal formation ``r`` (n, d) on a graph satisfies
``Omega @ [r 1] = 0``, is symmetric positive semi-definite with rank ``n - d - 1`` and is zero on non-edges.
The edge weights ``w_ij`` of the paper's eq. (4) are the off-diagonal entries of ``-Omega``.

Construction: ``Q`` is an orthonormal basis (n, n-d-1) of ``null([r 1]^T)``; every stress is ``Q M Q^T`` with ``M``
symmetric; the non-edge zeros are linear constraints on ``M``. Among the feasible ``M`` we take the one that
maximises ``lambda_min(M) / ||M||_F`` (the "most positive definite" stress: best conditioned follower dynamics).
The result is scaled so that the vector of edge weights has unit Euclidean norm and a positive trace.

This selection rule reproduces the paper's Table 1 (which is ``-Omega`` of its 6-vehicle triangle, scaled to unit
edge-weight norm; its first entry -0.3992 is a typo for -0.3922) within 1e-4 on every entry.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize

from groundstation.errors import FormationError

_TOL = 1e-9


def _sym_basis(k: int) -> np.ndarray:
    """Frobenius-orthonormal basis of the symmetric k x k matrices, shape (k(k+1)/2, k, k)."""
    rows, cols = np.triu_indices(k)
    basis = np.zeros((rows.size, k, k))
    idx = np.arange(rows.size)
    off = rows != cols
    basis[idx, rows, cols] = np.where(off, np.sqrt(0.5), 1.0)
    basis[idx, cols, rows] = np.where(off, np.sqrt(0.5), 1.0)
    return basis


def _max_min_eig(basis: np.ndarray) -> np.ndarray:
    """Unit-Frobenius combination ``M`` of ``basis`` (k, m, m), orthonormal, maximising lambda_min(M)."""
    k = basis.shape[0]

    def lam_min(c: np.ndarray) -> float:
        norm = float(np.linalg.norm(c))
        return float(np.linalg.eigvalsh(np.tensordot(c / norm, basis, axes=1))[0]) if norm > 0 else -np.inf

    if k == 1:
        c = np.array([1.0 if lam_min(np.array([1.0])) >= lam_min(np.array([-1.0])) else -1.0])
    elif k == 2:
        angles = np.linspace(0.0, 2 * np.pi, 721)
        values = [lam_min(np.array([np.cos(a), np.sin(a)])) for a in angles]
        a0 = angles[int(np.argmax(values))]
        step = angles[1]
        res = scipy.optimize.minimize_scalar(
            lambda a: -lam_min(np.array([np.cos(a), np.sin(a)])),
            bounds=(a0 - step, a0 + step),
            method="bounded",
            options={"xatol": 1e-12},
        )
        c = np.array([np.cos(res.x), np.sin(res.x)])
    else:  # concave objective on the unit ball: SLSQP with the eigenvector gradient, from the projected identity

        def objective(c: np.ndarray) -> tuple[float, np.ndarray]:
            values, vectors = np.linalg.eigh(np.tensordot(c, basis, axes=1))
            x = vectors[:, 0]
            return -values[0], -np.einsum("a,kab,b->k", x, basis, x)

        c0 = np.tensordot(basis, np.eye(basis.shape[1]), axes=([1, 2], [0, 1]))  # projection of the identity
        c0 = c0 / np.linalg.norm(c0) if np.linalg.norm(c0) > _TOL else np.ones(k) / np.sqrt(k)
        res = scipy.optimize.minimize(
            objective,
            c0,
            jac=True,
            method="SLSQP",
            options={"maxiter": 500, "ftol": 1e-12},
            constraints=[{"type": "ineq", "fun": lambda c: 1.0 - c @ c, "jac": lambda c: -2.0 * c}],
        )
        c = res.x if np.linalg.norm(res.x) > _TOL and lam_min(res.x) >= lam_min(c0) else c0
    c = c / np.linalg.norm(c)
    return np.tensordot(c, basis, axes=1)


def stress_matrix(
    nominal: np.ndarray, edges: tuple[tuple[int, int], ...] | list[tuple[int, int]]
) -> np.ndarray:
    """Stress matrix ``Omega`` (n, n) of ``nominal`` (n, d) on the undirected graph ``edges`` (0-based pairs).

    Raises FormationError when the nominal does not affinely span R^d (Lemma 1), when an edge is invalid, or
    when the graph admits no positive semi-definite stress of rank n - d - 1 (not universally rigid, Lemma 2).
    """
    r = np.asarray(nominal, dtype=float)
    if r.ndim != 2 or r.shape[0] < 1:
        raise FormationError(f"nominal formation must be an (n, d) array, got shape {r.shape}")
    n, d = r.shape
    if n < d + 1:
        raise FormationError(f"a {d}-D formation needs at least {d + 1} vehicles, got {n}")
    p_bar = np.hstack([r, np.ones((n, 1))])
    if np.linalg.matrix_rank(p_bar) != d + 1:
        raise FormationError(f"the nominal formation does not affinely span the {d}-D space (Lemma 1)")
    edge_set = set()
    for i, j in edges:
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise FormationError(f"edge ({i}, {j}) is not a pair of distinct vehicles 0..{n - 1}")
        edge_set.add((min(i, j), max(i, j)))
    q = scipy.linalg.null_space(p_bar.T)  # (n, n-d-1)
    k = q.shape[1]
    if k == 0:
        return np.zeros((n, n))
    non_edges = [(i, j) for i in range(n) for j in range(i + 1, n) if (i, j) not in edge_set]
    if non_edges:
        sym = _sym_basis(k)
        ii, jj = np.array(non_edges).T
        constraints = np.einsum("ea,sab,eb->es", q[ii], sym, q[jj])
        free = scipy.linalg.null_space(constraints)  # (s, f)
        if free.shape[1] == 0:
            raise FormationError(
                f"the graph with {len(edge_set)} edges admits no equilibrium stress for this formation"
            )
        basis = np.tensordot(
            free.T, sym, axes=1
        )  # (f, k, k), orthonormal because free has orthonormal columns
        m = _max_min_eig(basis)
    else:
        m = np.eye(k)  # complete graph: every M is feasible and the identity maximises lambda_min / ||M||_F
    if np.linalg.eigvalsh(m)[0] <= 1e-7:
        raise FormationError(
            f"the graph with {len(edge_set)} edges admits no positive semi-definite stress of rank {n - d - 1} "
            "(the formation is not universally rigid on it: add edges)"
        )
    omega = q @ m @ q.T
    omega = 0.5 * (omega + omega.T)
    iu = np.triu_indices(n, 1)
    omega /= np.linalg.norm(omega[iu])
    if non_edges:
        omega[ii, jj] = omega[jj, ii] = 0.0
    return omega
