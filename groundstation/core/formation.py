"""Nominal formation shapes and their affine images (Zhang et al. 2024, Section 2, eq. 3).

Body frame: x forward (along the formation heading), y right, metres, horizontal plane. A formation's slots are
``p*_i = A (r_i - r_mean) + center`` with ``A = scale * R(heading) @ shape_matrix`` (common (north, east) frame,
heading from north, clockwise). ``r`` (the nominal) always affinely spans the plane (Lemma 1); shapes that do not
(the line) are degenerate images with a singular ``shape_matrix``, so they keep the stress of a 2-D nominal.

Shapes (``spacing_m`` = distance between neighbours):
- ``square``: n = k*k (k >= 2) on a grid, complete graph: first the corners front-left, front-right, back-left,
  back-right (so the default leaders span the plane), then the other points row by row.
- ``triangle``: n = 4: apex 0 in front, base 1 (left), 2 (right), 3 (centre) as in the paper's flight tests;
  n = 6: the paper's triangle on a regular lattice, apex 0; 1 (left), 2 (right) in the middle row; 3 (left),
  4 (centre), 5 (right) on the base, with the paper's graph (Table 1 non-zeros).
- ``line``: abreast along body y. n = 4: the 4-triangle nominal flattened, evenly spaced (order 1, 3, 2, 0 from
  left to right, the apex moving to the right end). n = 6: the paper's triangle flattened with the paper's graph;
  the maths cannot make it evenly spaced: vehicles 1-5 end at 1, 2, 2, 1 spacings from vehicle 0 but vehicle 5 at 4
  (with 250 m spacing: 250, 500, 500, 250 and 1000 m, not the paper's 750 m); order 3, 1, 0, 4, 2, 5 from left to
  right, the triangle's own left-right order (no two slots meet in the blend from the triangle: they stay at least
  sqrt(3)/2 spacings apart). Other n >= 4: evenly spaced, index order from left to right, complete graph.
  Every blend (1 - u) I + u shape_matrix from the identity keeps a positive determinant until u = 1: changing
  between a triangle and its line never mirrors the formation.
"""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from groundstation.core.stress import stress_matrix
from groundstation.errors import FormationError

SHAPES = ("square", "triangle", "line")


class Role(enum.Enum):
    """A vehicle's role in the affine formation: leaders track their slots, followers the stress-weighted
    consensus of their neighbours."""

    LEADER = "leader"
    FOLLOWER = "follower"

#: The paper's 6-vehicle graph (Table 1 non-zeros), 0-based.
PAPER_EDGES_6 = ((0, 1), (0, 2), (0, 4), (1, 3), (1, 4), (1, 5), (2, 3), (2, 4), (2, 5), (3, 4), (4, 5))

_SQRT3_2 = np.sqrt(3.0) / 2.0


@dataclass(frozen=True, eq=False)
class Formation:
    """An affine formation: nominal shape, graph, stress, leaders and the map to the displayed shape."""

    shape: str
    nominal: np.ndarray  # (n, 2) body-frame (x forward, y right) nominal r, metres, centroid at 0
    edges: tuple[tuple[int, int], ...]  # undirected graph, 0-based, i < j
    stress: np.ndarray  # (n, n) stress matrix Omega (stress_matrix(nominal, edges))
    leaders: tuple[int, ...]  # 0-based leader indices, affinely spanning the plane (Lemma 3)
    shape_matrix: np.ndarray  # (2, 2) body-frame map applied to the nominal; singular for a line

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.nominal.shape[0])

    @cached_property
    def leader_mask(self) -> np.ndarray:
        """(n,) bool, True for leaders."""
        mask = np.zeros(self.n, dtype=bool)
        mask[list(self.leaders)] = True
        return mask

    @cached_property
    def body_slots_m(self) -> np.ndarray:
        """(n, 2) body-frame slot offsets from the centroid: ``shape_matrix @ r_i``, metres."""
        return self.nominal @ self.shape_matrix.T


def check_leaders(nominal: np.ndarray, leaders: tuple[int, ...] | list[int]) -> tuple[int, ...]:
    """Validated leader tuple: distinct indices whose nominal positions affinely span the plane (Lemma 3)."""
    n = nominal.shape[0]
    out = tuple(int(i) for i in leaders)
    if len(set(out)) != len(out) or any(not 0 <= i < n for i in out):
        raise FormationError(f"leaders must be distinct vehicle indices 0..{n - 1}, got {list(out)}")
    pts = nominal[list(out)]
    if len(out) < 3 or np.linalg.matrix_rank(np.hstack([pts, np.ones((len(out), 1))]), tol=1e-9) != 3:
        raise FormationError(
            f"leaders {list(out)} do not affinely span the plane (Lemma 3): need at least 3 not on one line"
        )
    return out


def _nominal(shape: str, n: int) -> tuple[np.ndarray, tuple[tuple[int, int], ...] | None, np.ndarray]:
    """(nominal in spacing units (n, 2), edges or None for the complete graph, shape_matrix)."""
    eye = np.eye(2)
    if shape == "square":
        k = round(np.sqrt(n))
        if n < 4 or k * k != n:
            raise FormationError(f"square needs a square number of vehicles (4, 9, 16, ...), got {n}")
        gx, gy = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float), indexing="ij")
        grid = np.column_stack([-gx.ravel(), gy.ravel()])
        corners = [0, k - 1, k * (k - 1), k * k - 1]
        order = corners + [i for i in range(n) if i not in corners]
        return grid[order], None, eye
    if shape == "triangle" or (shape == "line" and n in (4, 6)):
        if n == 4:
            r = np.array([[_SQRT3_2, 0.0], [0.0, -1.0], [0.0, 1.0], [0.0, 0.0]])
            flat = np.array([[0.0, 0.0], [2.0 / _SQRT3_2, 1.0]])  # y' = y + 2 x / h: apex to y = +2
            edges = None
        elif n == 6:
            r = np.array(
                [[2 * _SQRT3_2, 0.0], [_SQRT3_2, -0.5], [_SQRT3_2, 0.5], [0.0, -1.0], [0.0, 0.0], [0.0, 1.0]]
            )
            # the paper's line: 1, 2, 2, 1, 4 spacings from vehicle 0. Of the two flattenings that give these
            # distances (y' = +-(3 y - x / (2 h))) this one keeps the triangle's left-right order (det of the
            # blend (1 - u) I + u flat stays positive): the other mirrors it, so a quarter of the way through a
            # blend from the triangle the slots collapse onto a line and every pair with equal x meets (vehicles
            # 2 and 3, 1-based, swap sides; 4 and 6 too)
            flat = np.array([[0.0, 0.0], [-0.5 / _SQRT3_2, 3.0]])
            edges = PAPER_EDGES_6
        else:
            raise FormationError(f"triangle needs 4 or 6 vehicles, got {n}")
        return r, edges, (eye if shape == "triangle" else flat)
    if shape == "line":
        if n < 4:
            raise FormationError(f"line needs at least 4 vehicles, got {n}")
        r = np.column_stack([np.zeros(n), np.arange(n, dtype=float)])
        r[0, 0] = 1.0  # lifts vehicle 0 off the line so the nominal spans the plane
        return r, None, np.array([[0.0, 0.0], [0.0, 1.0]])
    raise FormationError(f"unknown formation shape {shape!r} (expected one of {', '.join(SHAPES)})")


def make_formation(
    shape: str,
    n: int,
    spacing_m: float,
    leaders: tuple[int, ...] | list[int] | None = None,
    edges: tuple[tuple[int, int], ...] | list[tuple[int, int]] | None = None,
) -> Formation:
    """Formation of ``n`` vehicles in ``shape`` with neighbours ``spacing_m`` apart.

    ``leaders`` defaults to (0, 1, 2); ``edges`` to the shape's default graph. Raises FormationError naming the
    problem for an unknown shape, an impossible count, a non-positive spacing, bad leaders or a bad graph.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
        raise FormationError(f"number of vehicles must be an integer, got {n!r}")
    if not np.isfinite(spacing_m) or spacing_m <= 0:
        raise FormationError(f"spacing must be a positive number of metres, got {spacing_m}")
    unit, default_edges, shape_matrix = _nominal(shape, int(n))
    r = unit * float(spacing_m)
    r = r - r.mean(axis=0)
    if edges is None:
        edges = default_edges or tuple(itertools.combinations(range(n), 2))
    edges = tuple(sorted({(min(int(i), int(j)), max(int(i), int(j))) for i, j in edges}))
    lead = check_leaders(r, (0, 1, 2) if leaders is None else leaders)
    omega = stress_matrix(r, edges)
    return Formation(
        shape=shape, nominal=r, edges=edges, stress=omega, leaders=lead, shape_matrix=shape_matrix
    )


def rotation_ne(heading_rad: float) -> np.ndarray:
    """(2, 2) rotation taking body (forward, right) to (north, east) for a heading from north, clockwise."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return np.array([[c, -s], [s, c]])


def slot_positions_ne(
    formation: Formation, center_ne_m: np.ndarray, heading_rad: float, scale: float = 1.0
) -> np.ndarray:
    """(n, 2) common-frame (north, east) slot targets ``A r + b``, centroid at ``center_ne_m`` (2,)."""
    a = scale * rotation_ne(heading_rad)
    return formation.body_slots_m @ a.T + np.asarray(center_ne_m, dtype=float)


def slot_velocities_ne(
    formation: Formation,
    center_vel_ne_mps: np.ndarray,
    heading_rad: float,
    heading_rate_radps: float = 0.0,
    scale: float = 1.0,
    scale_rate_per_s: float = 0.0,
) -> np.ndarray:
    """(n, 2) slot velocities (m/s, north/east) of a formation moving, turning and scaling: ``dA/dt r + db/dt``."""
    rot = rotation_ne(heading_rad)
    d_rot = rot @ np.array([[0.0, -1.0], [1.0, 0.0]])  # dR/dheading
    a_dot = scale_rate_per_s * rot + scale * heading_rate_radps * d_rot
    return formation.body_slots_m @ a_dot.T + np.asarray(center_vel_ne_mps, dtype=float)
