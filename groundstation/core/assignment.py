"""Which vehicle flies to which slot, and in what order, for a formation start or change.

PURE (numpy/scipy only, no I/O). Follows Turpin, Michael & Kumar's CAPT (concurrent assignment and planning of
trajectories): the assignment minimising the sum of squared distances from the starts to the goals, flown as
synchronised straight lines (every vehicle at the same fraction of its own segment at the same time), keeps every
two vehicles at least ``delta / sqrt(2)`` apart when all starts and all goals are at least ``delta`` apart.

Two things can break that guarantee here, and both are handled:

- Roles stay with the vehicles: the leaders (fleet indices) must sit on slots whose NOMINAL points affinely span
  the plane (Zhang et al. 2024, Lemma 3), otherwise the stress-matrix follower law is undefined. ``assign_slots``
  finds the cheapest assignment under that constraint (Hungarian algorithm, ``linear_sum_assignment``, inside an
  exact branch and bound over which leader leaves the line the others sit on); the constrained optimum need not be
  CAPT's.
- Starts may be the vehicles' real positions, closer than ``delta``.

``plan_path`` then checks the closest approach of the synchronised straight lines (exact: the distance of two
points moving linearly in the same parameter is the distance of a segment to the origin) and, when it is below
the required separation, **sequences** the change (``plan_phases``): vehicles move in phases, each phase a
synchronised straight motion of a subset while the others hold (those done at their goals, the others at their
starts), each phase conflict-free by the same exact test. When no sequence is clear (two paths that pass close to
each other's ends, whatever the order), the change is flown **expanded**: the slots first grow about the centre
(a scaled copy: no distance shrinks), the change runs at that scale (every distance of a straight-line change
scales with it), the new slots then shrink back to size. Sequencing was preferred to per-vehicle time scaling
because each leg stays a single straight-line blend, so its closest approach is exact (no sampling) and its
duration is set by one acceleration bound.

Index conventions: "vehicle" = fleet index (row of the start array), "slot" = row of the goal array (the
formation's nominal order); ``slot_of_vehicle[i]`` is the slot vehicle ``i`` takes.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from groundstation.core.formation import Formation, check_leaders
from groundstation.errors import FormationError

_BIG = 1e30
_SPAN_TOL = 1e-9


def squared_distances(start_m: np.ndarray, goal_m: np.ndarray) -> np.ndarray:
    """(n, n) cost: squared distance from start ``i`` (row) to goal ``j`` (column)."""
    diff = np.asarray(start_m, dtype=float)[:, None, :] - np.asarray(goal_m, dtype=float)[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)


def leaders_span(nominal: np.ndarray, leaders: tuple[int, ...] | list[int], slot_of_vehicle: np.ndarray) -> bool:
    """Whether the leader vehicles' slots have nominal points that affinely span the plane."""
    if len(leaders) < 3:
        return False
    pts = np.asarray(nominal, dtype=float)[np.asarray(slot_of_vehicle)[list(leaders)]]
    return _affine_rank(pts) == 3


def _affine_rank(points: np.ndarray) -> int:
    scale = max(1.0, float(np.abs(points).max(initial=0.0)))
    return int(np.linalg.matrix_rank(np.hstack([points / scale, np.ones((len(points), 1))]), tol=_SPAN_TOL))


def _solve(cost: np.ndarray, forced: dict[int, int], forbidden: frozenset[tuple[int, int]]) -> np.ndarray | None:
    """Cheapest assignment with the ``forced`` vehicle -> slot pairs, without the ``forbidden`` ones; or None."""
    c = cost.copy()
    for v, s in forbidden:
        c[v, s] = _BIG
    for v, s in forced.items():
        keep = c[v, s]
        c[v, :] = _BIG
        c[:, s] = _BIG
        c[v, s] = keep
    rows, cols = linear_sum_assignment(c)
    if np.any(c[rows, cols] >= _BIG):
        return None
    out = np.empty(len(cols), dtype=int)
    out[rows] = cols
    return out


def assign_slots(
    start_m: np.ndarray,
    goal_m: np.ndarray,
    *,
    nominal: np.ndarray | None = None,
    leaders: tuple[int, ...] | list[int] = (),
    prefer: np.ndarray | None = None,
) -> np.ndarray:
    """Minimum sum of squared distances assignment (n,) int: ``slot_of_vehicle[i]`` is the goal row of vehicle i.

    ``start_m`` (n, 2) vehicle (or current slot) positions, ``goal_m`` (n, 2) slot positions in the same frame.
    With ``nominal`` (n, 2, the goals' nominal points) and ``leaders``, only assignments putting the leaders on
    nominal points that affinely span the plane are allowed (FormationError if none is). Exact ties are broken
    toward ``prefer`` (n,) (default: the identity), so a change that does not need a permutation keeps the order.
    """
    start = np.asarray(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    n = len(start)
    if goal.shape != start.shape:
        raise FormationError(f"{len(goal)} slots for {n} vehicles")
    cost = squared_distances(start, goal)
    preferred = np.arange(n) if prefer is None else np.asarray(prefer, dtype=int)
    # tie-break: a tiny cost on leaving the preferred slot (far below any real difference in metres squared)
    bias = 1e-9 * max(1.0, float(cost.max(initial=0.0)))
    cost = cost + bias
    cost[np.arange(n), preferred] -= bias
    if nominal is None or not leaders:
        return _solve(cost, {}, frozenset())
    nominal = np.asarray(nominal, dtype=float)
    leaders = tuple(int(i) for i in leaders)
    if _affine_rank(nominal) != 3 or len(leaders) < 3:
        raise FormationError("the leaders cannot span the plane on this formation's nominal points")
    best: tuple[float, np.ndarray | None] = (np.inf, None)
    stack: list[tuple[dict[int, int], frozenset[tuple[int, int]]]] = [({}, frozenset())]
    while stack:  # branch and bound; each node's Hungarian optimum is a lower bound of its subtree
        forced, forbidden = stack.pop()
        sol = _solve(cost, forced, forbidden)
        if sol is None:
            continue
        value = float(cost[np.arange(n), sol].sum())
        if value >= best[0]:
            continue
        if leaders_span(nominal, leaders, sol):
            best = (value, sol)
            continue
        # the leaders' slots are collinear: some leader must take a slot off their line. Branch k forces
        # (leader, slot) pair k and forbids the earlier pairs: the children partition the feasible set.
        pts = nominal[sol[list(leaders)]]
        origin = pts[0]
        direction = pts[np.argmax(np.linalg.norm(pts - origin, axis=1))] - origin
        normal = np.array([-direction[1], direction[0]])
        normal /= max(float(np.linalg.norm(normal)), 1e-300)
        off = np.flatnonzero(np.abs((nominal - origin) @ normal) > 1e-9 * max(1.0, float(np.abs(nominal).max())))
        pairs = [(v, s) for v in leaders if v not in forced for s in off.tolist() if (v, s) not in forbidden]
        pairs = [(v, s) for v, s in pairs if s not in forced.values()]
        for k, (v, s) in enumerate(pairs):
            stack.append(({**forced, v: s}, forbidden | frozenset(pairs[:k])))
    if best[1] is None:
        raise FormationError(f"no assignment puts leaders {list(leaders)} on slots that span the plane")
    return best[1]


def closest_approach(start_m: np.ndarray, goal_m: np.ndarray) -> tuple[float, int, int]:
    """Smallest distance between two of n points moving on synchronised straight lines from ``start_m`` to
    ``goal_m`` (n, 2) (any common time scaling), and the pair (i < j); (inf, -1, -1) for fewer than 2 points."""
    start = np.asarray(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    n = len(start)
    if n < 2:
        return float("inf"), -1, -1
    i, j = np.triu_indices(n, 1)
    dist = segment_gaps(start[i] - start[j], (goal[i] - goal[j]) - (start[i] - start[j]))
    k = int(np.argmin(dist))
    return float(dist[k]), int(i[k]), int(j[k])


def segment_gaps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min over u in [0, 1] of |a + u b| for rows of (..., k): the closest approach of two points whose offset
    moves on a straight line from ``a`` to ``a + b``."""
    bb = np.einsum("...k,...k->...", b, b)
    u = np.clip(-np.einsum("...k,...k->...", a, b) / np.where(bb > 0, bb, 1.0), 0.0, 1.0)
    gap = a + u[..., None] * b
    return np.sqrt(np.einsum("...k,...k->...", gap, gap))


def plan_phases(start_m: np.ndarray, goal_m: np.ndarray, min_separation_m: float) -> list[np.ndarray] | None:
    """Split a change into phases (each an index array of vehicles moving together; the others hold) whose
    synchronised straight-line motions keep every two vehicles at least ``min_separation_m`` apart.

    One phase (every moving vehicle) when the whole change is clear; an empty list when nothing moves; None when
    no sequence found (greedy: each phase takes the remaining vehicles minus, one by one, the one in most
    conflicts) is clear. Pairs that are too close while both hold (e.g. two real start positions) do not count.
    """
    start = np.asarray(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    n = len(start)
    moving = np.linalg.norm(goal - start, axis=1) > 1e-9
    remaining = [int(v) for v in np.flatnonzero(moving)]
    if not remaining:
        return []
    if n < 2 or closest_approach(start, goal)[0] >= min_separation_m:
        return [np.array(remaining)]
    pos = start.copy()
    i, j = np.triu_indices(n, 1)
    phases: list[np.ndarray] = []
    while remaining:
        group = list(remaining)
        while group:
            target = pos.copy()
            target[group] = goal[group]
            gaps = segment_gaps(pos[i] - pos[j], (target[i] - target[j]) - (pos[i] - pos[j]))
            in_group = np.isin(i, group) | np.isin(j, group)
            bad = in_group & (gaps < min_separation_m)
            if not bad.any():
                break
            counts = np.bincount(np.concatenate([i[bad], j[bad]]), minlength=n)
            counts[[v for v in range(n) if v not in group]] = -1
            worst = int(np.argmax(counts))  # ties: the lowest index
            group.remove(worst)
        if not group:
            return None
        phases.append(np.array(sorted(group)))
        pos[group] = goal[group]
        remaining = [v for v in remaining if v not in group]
    return phases


def phase_waypoints(start_m: np.ndarray, goal_m: np.ndarray, phases: list[np.ndarray]) -> list[np.ndarray]:
    """The configurations (n, 2) at the end of each phase of ``plan_phases`` (the last is ``goal_m``)."""
    pos = np.asarray(start_m, dtype=float).copy()
    goal = np.asarray(goal_m, dtype=float)
    out = []
    for group in phases:
        pos = pos.copy()
        pos[group] = goal[group]
        out.append(pos)
    return out


def path_closest_approach(start_m: np.ndarray, waypoints: list[np.ndarray]) -> float:
    """Closest approach of two vehicles moving from ``start_m`` through each configuration of ``waypoints`` in
    turn (n, 2 each), every leg a synchronised straight-line motion; inf if nothing moves. Pairs that hold still
    during a leg count only if one of them moves in another (two close real start positions do not count)."""
    pos = np.asarray(start_m, dtype=float)
    n = len(pos)
    if n < 2:
        return float("inf")
    i, j = np.triu_indices(n, 1)
    best = float("inf")
    for target in waypoints:
        target = np.asarray(target, dtype=float)
        moving = np.linalg.norm(target - pos, axis=1) > 1e-12
        involved = moving[i] | moving[j]
        if involved.any():
            gaps = segment_gaps(pos[i] - pos[j], (target[i] - target[j]) - (pos[i] - pos[j]))
            best = min(best, float(gaps[involved].min()))
        pos = target
    return best


def plan_path(start_m: np.ndarray, goal_m: np.ndarray, min_separation_m: float,
              max_scale: float = 3.0) -> tuple[list[np.ndarray], float]:  # fmt: skip
    """Configurations (each (n, 2), the last ``goal_m``) that take the slots ``start_m`` (offsets from the
    formation centre) to ``goal_m`` by synchronised straight legs keeping them ``min_separation_m`` apart, and
    the closest approach on that path. In order of preference:

    1. one leg (CAPT's synchronised straight lines);
    2. ``plan_phases``' sequence of legs (subsets moving in turn);
    3. expand, change, contract: the start grows about the centre by a factor ``k`` (a scaled copy: no two slots
       get closer), the change is flown at that scale (every distance of a straight-line change scales with
       ``k``), the goal shrinks back (distances shrink to the goal's own); ``k`` just large enough (at most
       ``max_scale``), the change at scale sequenced by ``plan_phases`` if needed.

    When none keeps the separation, the one-leg path (or the expansion at ``max_scale``, whichever comes closer
    to it) with its closest approach (< ``min_separation_m``)."""
    start = np.asarray(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    if np.all(np.linalg.norm(goal - start, axis=1) <= 1e-12):
        return [], float("inf")
    direct = [goal]
    closest = path_closest_approach(start, direct)
    if closest >= min_separation_m:
        return direct, closest
    phases = plan_phases(start, goal, min_separation_m)
    if phases is not None:
        path = phase_waypoints(start, goal, phases)
        return path, path_closest_approach(start, path)
    best = (direct, closest)
    if closest > 0:
        scale = min(max_scale, 1.05 * min_separation_m / closest)
        for inner in (None, plan_phases(scale * start, scale * goal, min_separation_m)):
            middle = [scale * goal] if inner is None else phase_waypoints(scale * start, scale * goal, inner)
            path = [scale * start, *middle, goal]
            gap = path_closest_approach(start, path)
            if gap >= min_separation_m:
                return path, gap
            if gap > best[1]:
                best = (path, gap)
    return best


def permute_formation(formation: Formation, slot_of_vehicle: np.ndarray, leaders: tuple[int, ...]) -> Formation:
    """``formation`` re-indexed to fleet order: vehicle ``i`` takes nominal slot ``slot_of_vehicle[i]``.

    Nominal rows, graph and stress follow (``stress'[i, j] = stress[s_i, s_j]``: still the stress of the permuted
    nominal, same edge weights); ``leaders`` are fleet indices (FormationError if their slots do not span)."""
    perm = np.asarray(slot_of_vehicle, dtype=int)
    n = formation.n
    if sorted(perm.tolist()) != list(range(n)):
        raise FormationError(f"{perm.tolist()} is not a permutation of 0..{n - 1}")
    if np.array_equal(perm, np.arange(n)) and tuple(leaders) == formation.leaders:
        return formation
    vehicle_of_slot = np.argsort(perm)
    nominal = formation.nominal[perm]
    pairs = ((int(vehicle_of_slot[a]), int(vehicle_of_slot[b])) for a, b in formation.edges)
    edges = tuple(sorted((min(i, j), max(i, j)) for i, j in pairs))
    return Formation(
        shape=formation.shape,
        nominal=nominal,
        edges=edges,
        stress=formation.stress[np.ix_(perm, perm)],
        leaders=check_leaders(nominal, leaders),
        shape_matrix=formation.shape_matrix,
    )

