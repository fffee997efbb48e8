"""Stress matrix: Lemma 2 properties, the paper's Table 1, clear errors."""

import itertools

import numpy as np
import pytest

from groundstation.core import PAPER_EDGES_6, make_formation, stress_matrix
from groundstation.errors import FormationError

# The paper's Table 1 (-Omega of the 6-vehicle triangle); its first entry is printed as -0.3992, a typo for -0.3922
# (the row must sum to zero).
TABLE_1 = np.array(
    [
        [-0.3922, 0.3922, 0.3922, 0, -0.3922, 0],
        [0.3922, -0.7845, 0, 0.1961, 0.3922, -0.1961],
        [0.3922, 0, -0.7845, -0.1961, 0.3922, 0.1961],
        [0, 0.1961, -0.1961, -0.1961, 0.1961, 0],
        [-0.3922, 0.3922, 0.3922, 0.1961, -0.7845, 0.1961],
        [0, -0.1961, 0.1961, 0, 0.1961, -0.1961],
    ]
)

CASES = [
    ("square", 4),
    ("square", 9),
    ("triangle", 4),
    ("triangle", 6),
    ("line", 4),
    ("line", 6),
    ("line", 7),
]


@pytest.mark.parametrize(("shape", "n"), CASES)
def test_stress_properties(shape, n):
    f = make_formation(shape, n, 5.0)
    omega = f.stress
    p_bar = np.hstack([f.nominal, np.ones((n, 1))])
    assert np.allclose(omega, omega.T)
    assert np.abs(omega @ p_bar).max() < 1e-9
    eig = np.linalg.eigvalsh(omega)
    assert eig.min() > -1e-9
    assert np.linalg.matrix_rank(omega, tol=1e-8) == n - 3
    edges = set(f.edges)
    for i, j in itertools.combinations(range(n), 2):
        if (i, j) not in edges:
            assert omega[i, j] == 0.0


def test_table_1_nominal_is_the_paper_triangle():
    # Table 1's null space contains [r 1] of the paper's triangle (apex 1; 2, 3; 4, 5, 6, 4 on the side of 2).
    r = make_formation("triangle", 6, 1.0).nominal
    assert np.abs(TABLE_1 @ np.hstack([r, np.ones((6, 1))])).max() < 1e-3
    assert np.linalg.matrix_rank(TABLE_1, tol=1e-3) == 3


def test_stress_reproduces_table_1():
    r = make_formation("triangle", 6, 250.0).nominal
    omega = stress_matrix(r, PAPER_EDGES_6)
    scaled = omega * np.linalg.norm(TABLE_1) / np.linalg.norm(omega)
    assert np.abs(-scaled - TABLE_1).max() < 1e-4
    # Table 1 already has unit edge-weight norm, which is the solver's own scaling.
    assert np.abs(-omega - TABLE_1).max() < 1e-4


def test_stress_does_not_depend_on_the_affine_image():
    r = make_formation("triangle", 6, 1.0).nominal
    sheared = r @ np.array([[2.0, 0.3], [0.0, 0.5]]).T + [7.0, -3.0]
    assert np.allclose(stress_matrix(r, PAPER_EDGES_6), stress_matrix(sheared, PAPER_EDGES_6), atol=1e-9)


def test_graph_without_stress_is_refused():
    r = make_formation("triangle", 6, 1.0).nominal
    path = [(i, i + 1) for i in range(5)]
    with pytest.raises(FormationError, match="admits no"):
        stress_matrix(r, path)


def test_collinear_nominal_is_refused():
    r = np.column_stack([np.arange(5.0), np.zeros(5)])
    with pytest.raises(FormationError, match="affinely span"):
        stress_matrix(r, list(itertools.combinations(range(5), 2)))


def test_bad_edge_is_refused():
    r = make_formation("square", 4, 1.0).nominal
    with pytest.raises(FormationError, match=r"edge \(0, 7\)"):
        stress_matrix(r, [(0, 7)])


def test_custom_graph_through_make_formation():
    f = make_formation("triangle", 6, 250.0, edges=PAPER_EDGES_6)
    assert np.abs(-f.stress - TABLE_1).max() < 1e-4
    with pytest.raises(FormationError, match="admits no"):
        make_formation("triangle", 6, 250.0, edges=[(0, 1), (1, 2), (2, 3), (3, 4), (4, 5)])


def test_sparse_graph_on_a_larger_formation():
    # 9-vehicle grid without four edges: a 17-dimensional stress family, solved numerically.
    removed = [(0, 3), (1, 2), (4, 8), (5, 7)]
    edges = [e for e in itertools.combinations(range(9), 2) if e not in removed]
    f = make_formation("square", 9, 4.0, edges=edges)
    p_bar = np.hstack([f.nominal, np.ones((9, 1))])
    assert np.abs(f.stress @ p_bar).max() < 1e-9
    assert np.linalg.eigvalsh(f.stress)[3] > 0.1  # rank 6, clearly positive definite on the complement
    assert all(f.stress[i, j] == 0.0 for i, j in removed)
