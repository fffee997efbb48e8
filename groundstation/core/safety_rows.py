"""The safety filter's per-tick constraint rows (vehicle pairs, bodies, fence edges) and its predicted clearance:
loops over vehicles, pairs, bodies (or edges) and plan samples, compiled by numba for one signature each when this
module is imported (cached on disk: the first import after an install compiles for a few seconds), so that no
call in flight waits for a compiler. Arrays must be C-contiguous, of the dtypes the signatures give.

Frame and units: common NED, horizontal, as complex numbers ``north + 1j east``; metres, seconds, m/s. Shapes:
``pc`` (S, n) the reference (braking) plan's positions at the S samples; ``now`` (n,) the positions now; ``ub``
(n,) the brake commands; ``ext`` (n,) the dead-reckoning margins; ``kv`` (nk,) the known vehicles' indices.

Each row is ``Re(conj(nrm) u_i) >= bh`` for vehicle i (see ``core.safety``: the discrete-time CBF condition
``h(next plan) >= (1 - gamma) h(current plan)`` linearised at the reference plan). The arithmetic is that of the
array expressions these kernels replace, in the same order; numpy's vectorised complex magnitude and products
round differently from ``math.hypot`` and plain products, so rows and commands agree with them to ~1e-10.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["body_clearance", "body_rows", "fence_clearance", "fence_rows", "pair_rows"]

_C1, _C2, _F1, _F2, _F3 = (numba.complex128[::1], numba.complex128[:, ::1], numba.float64[::1],
                           numba.float64[:, ::1], numba.float64[:, :, ::1])  # fmt: skip
_I1, _B1, _F = numba.int64[::1], numba.boolean[::1], numba.float64


@numba.njit((_C2, _C1, _C1, _F1, _I1, _C2, _F2, _F1, _C1, _F1, _F, _F1, _B1, _F1), cache=True)
def body_rows(pc, now, ub, ext, kv, centres, req, sign, now_c, now_req, gamma, inv_q, q_ok, rec):
    """Rows of each known vehicle against each body (obstacle r_c + margin, fence circle R - margin with sign -1,
    other bodies): ``centres``/``req`` (S, m) per sample, ``sign`` (m,), the bodies now ``now_c``/``now_req`` (m,),
    ``rec`` (m,) the most a violated row asks (m/s). Returns nrm, bh (S, nk m) and h_now (nk m,), vehicle-major."""
    s_count, nk, m = pc.shape[0], kv.size, centres.shape[1]
    nrm = np.empty((s_count, nk * m), np.complex128)
    bh = np.empty((s_count, nk * m))
    h_now = np.empty(nk * m)
    for a in range(nk):
        i = kv[a]
        for j in range(m):
            col = a * m + j
            b = sign[j]
            h_min = np.inf
            for s in range(s_count):
                d = pc[s, i] - centres[s, j]
                dist = math.hypot(d.real, d.imag)
                scale = 1.0 / max(dist, 1e-9)  # numpy divides a complex by a real as by (real + 0j): x (1 / real)
                nrm[s, col] = complex(b * d.real * scale, b * d.imag * scale)
                h = b * (dist - req[s, j]) - ext[i]
                bh[s, col] = h
                h_min = min(h_min, h)
            d_now = now[i] - now_c[j]
            h_min = min(h_min, b * (math.hypot(d_now.real, d_now.imag) - now_req[j]) - ext[i])
            h_now[col] = h_min
            u = ub[i]
            for s in range(s_count):
                row = min(((1 - gamma) * h_min - bh[s, col]) * inv_q[s], rec[j]) if q_ok[s] else -np.inf
                n_s = nrm[s, col]
                bh[s, col] = row + (n_s.real * u.real + n_s.imag * u.imag)
    return nrm, bh, h_now


@numba.njit((_C2, _C1, _C1, _F1, _I1, _C1, _C1, _C1, _F1, numba.boolean, _F, _F, _F1, _B1, _F), cache=True)
def fence_rows(pc, now, ub, ext, kv, z, edge, inward, offset, convex, margin, gamma, inv_q, q_ok, recovery):
    """Rows of each known vehicle against each fence edge (polygon vertices ``z``, edges ``edge``, inward unit
    normals ``inward`` and offsets ``offset``, (E,)): one half-plane per edge if ``convex``, else per vehicle the
    line through the edge's closest point to it. Returns nrm, bh (S, nk E), h_now (nk E,), the projections
    ``proj`` (S, nk, E), the offsets ``off`` and normals ``nrm_e`` (nk, E) used, and the smallest clearance now."""
    s_count, nk, e_count = pc.shape[0], kv.size, z.size
    nrm = np.empty((s_count, nk * e_count), np.complex128)
    bh = np.empty((s_count, nk * e_count))
    h_now = np.empty(nk * e_count)
    proj = np.empty((s_count, nk, e_count))
    off = np.empty((nk, e_count))
    nrm_e = np.empty((nk, e_count), np.complex128)
    clear = np.inf
    for a in range(nk):
        i = kv[a]
        p_now = now[i]
        for e in range(e_count):
            if convex:
                n_e, o_e = inward[e], offset[e]
            else:
                rel = p_now - z[e]
                ed = edge[e]
                length = math.hypot(ed.real, ed.imag)
                t = min(max((ed.real * rel.real + ed.imag * rel.imag) / (length**2), 0.0), 1.0)
                closest = z[e] + complex(t * ed.real, t * ed.imag)
                away = p_now - closest
                dist = math.hypot(away.real, away.imag)
                if dist > 1e-9:
                    scale = 1.0 / max(dist, 1e-9)
                    n_e = complex(away.real * scale, away.imag * scale)
                else:
                    n_e = inward[e]
                o_e = n_e.real * closest.real + n_e.imag * closest.imag
            nrm_e[a, e], off[a, e] = n_e, o_e
            col = a * e_count + e
            h_min = np.inf
            for s in range(s_count):
                p = pc[s, i]
                pr = n_e.real * p.real + n_e.imag * p.imag
                proj[s, a, e] = pr
                h = pr - o_e - margin - ext[i]
                bh[s, col] = h
                h_min = min(h_min, h)
            h_min = min(h_min, (n_e.real * p_now.real + n_e.imag * p_now.imag) - o_e - margin - ext[i])
            h_now[col] = h_min
            clear = min(clear, h_min + margin + ext[i])
            u = ub[i]
            for s in range(s_count):
                row = min(((1 - gamma) * h_min - bh[s, col]) * inv_q[s], recovery) if q_ok[s] else -np.inf
                bh[s, col] = row + (n_e.real * u.real + n_e.imag * u.imag)
                nrm[s, col] = n_e
    return nrm, bh, h_now, proj, off, nrm_e, clear


@numba.njit((_C2, _C1, _F1, _C1, _I1, _C2, _F1, _F1, _C1), cache=True)
def body_clearance(pc, now, q, delta_u, kv, centres, raw, sign, now_c):
    """Smallest clearance (m) of the plan sent (the reference plan moved by ``q`` (S,) times the command's change
    ``delta_u`` (n,)) to the bodies (``sign`` (dist - raw)), now and at every sample."""
    best = np.inf
    for a in range(kv.size):
        i = kv[a]
        du = delta_u[i]
        for s in range(pc.shape[0]):
            p = pc[s, i] + complex(q[s] * du.real, q[s] * du.imag)
            for j in range(centres.shape[1]):
                d = p - centres[s, j]
                best = min(best, sign[j] * (math.hypot(d.real, d.imag) - raw[j]))
        for j in range(now_c.size):
            d = now[i] - now_c[j]
            best = min(best, sign[j] * (math.hypot(d.real, d.imag) - raw[j]))
    return best


@numba.njit((_F3, _F2, _C2, _I1, _C1, _F1, _C1), cache=True)
def fence_clearance(proj, off, nrm_e, kv, now, q, delta_u):
    """Smallest clearance (m) inside the fence's half-planes (``fence_rows``' proj, off, nrm_e) of the plan sent,
    now and at every sample."""
    best = np.inf
    for a in range(kv.size):
        i = kv[a]
        du, p_now = delta_u[i], now[i]
        for e in range(off.shape[1]):
            n_e = nrm_e[a, e]
            shift = n_e.real * du.real + n_e.imag * du.imag
            for s in range(proj.shape[0]):
                best = min(best, proj[s, a, e] + q[s] * shift - off[a, e])
            best = min(best, (n_e.real * p_now.real + n_e.imag * p_now.imag) - off[a, e])
    return best


@numba.njit((_C2, _C1, _C1, _F1, _I1, _I1, _F, _F, _F1, _B1, _F), cache=True)
def pair_rows(pc, now, ub, ext, ii, jj, pair_req, gamma, inv_q, q_ok, recovery):
    """Rows of the pairs (``ii``, ``jj``) (p,) on the relative command u_i - u_j, each vehicle giving at most
    ``recovery`` (m/s) to a violated row. Returns nrm, bh, delta (S, p): the unit normals, bounds and the
    reference plan's pair offsets."""
    s_count, p_count = pc.shape[0], ii.size
    nrm = np.empty((s_count, p_count), np.complex128)
    bh = np.empty((s_count, p_count))
    delta = np.empty((s_count, p_count), np.complex128)
    for c in range(p_count):
        i, j = ii[c], jj[c]
        req = pair_req + ext[i] + ext[j]
        h_min = np.inf
        for s in range(s_count):
            d = pc[s, i] - pc[s, j]
            delta[s, c] = d
            dist = math.hypot(d.real, d.imag)
            if dist > 1e-9:
                scale = 1.0 / max(dist, 1e-9)
                nrm[s, c] = complex(d.real * scale, d.imag * scale)
            else:
                nrm[s, c] = 1.0
            h = dist - req
            bh[s, c] = h
            h_min = min(h_min, h)
        d_now = now[i] - now[j]
        h_min = min(h_min, math.hypot(d_now.real, d_now.imag) - req)
        du = ub[i] - ub[j]
        for s in range(s_count):
            row = min(((1 - gamma) * h_min - bh[s, c]) * inv_q[s], 2.0 * recovery) if q_ok[s] else -np.inf
            n_s = nrm[s, c]
            bh[s, c] = row + (n_s.real * du.real + n_s.imag * du.imag)
    return nrm, bh, delta
