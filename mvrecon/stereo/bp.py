"""Loopy belief propagation for stereo (Felzenszwalb & Huttenlocher 2006): min-sum, coarse to fine.

The energy over the 4-connected grid is ``E(f) = sum_p C(p, f_p) + sum_pq V_pq(f_p - f_q)`` with the
truncated-linear discontinuity cost ``V_pq(t) = min(s |t|, K_pq)``: slope ``s`` per unit of disparity
change and truncation ``K_pq``, lowered across intensity edges (as SGM's ``P2``), never below ``s``.

Each message ``m_pq(f_q) = min_fp (h(f_p) + V_pq(f_p - f_q))``, ``h = C(p, .) + sum`` of the messages
into ``p`` from its other neighbours, takes O(D) instead of O(D^2): a two-pass distance transform
(``h(d) = min(h(d), h(d -+ 1) + s)``) then ``min(., min h + K)``. Messages are normalised (their
minimum subtracted) so that they stay bounded on loopy graphs.

Pixels are updated in a checkerboard: one colour per iteration reads only the other colour's
messages, so the update is in place and parallel over rows (FH's bipartite speed-up). The
coarse-to-fine scheme runs the same iterations on a pyramid whose data costs are the sums over
2x2 blocks; each level's messages start from its parent's, so a few iterations per level carry
information across the whole image.

On a tree (a single scanline) min-sum BP is exact: the beliefs are the min-marginals of the energy,
and their argmin the minimum (tests/test_stereo_global.py checks this against dynamic programming).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..kernels.wta import winner

__all__ = ["bp_energy", "bp_optimise", "edge_truncations"]

# neighbour offsets (dy, dx) of the four message directions; messages are stored at the receiver:
# ``M[k, y, x]`` is the message pixel (y, x) receives from (y - DY[k], x - DX[k])
#   k = 0: from above, 1: from below, 2: from the left, 3: from the right


# reassociation lets the loops over d vectorise; no "no-infinities" or "no-NaN" assumption, which
# would make any infinite cost (or start value) undefined behaviour
@njit(cache=True, parallel=True, fastmath={"reassoc", "nsz", "contract", "arcp"})
def _bp_iterations(C, M, Kh, Kv, s, iterations, start):
    """Checkerboard min-sum updates of the messages ``M`` (4, H, W, D) in place.

    ``Kh`` (H, W): truncation of the edge between (y, x) and (y, x + 1); ``Kv`` (H, W): between (y, x)
    and (y + 1, x). A pixel sends to each neighbour ``min_t h(t) + min(s |t - d|, K)``, ``h`` = its data
    cost plus the messages from its three other neighbours: the two-pass distance transform, then the
    truncation at ``min h + K`` (FH 2006, sec. 3); the minimum of the result is ``min h``, which the
    normalisation subtracts.

    The arithmetic runs in the type of ``start`` (1,), whose value starts the running minima (above
    every sum of a cost and messages): int32 for 8- and 16-bit integer costs and integer penalties,
    whose messages are then exact and whose recurrences (an add and a min per step) are shorter
    dependency chains than float32's (teddy's BP: 216 -> 158 ms, ``scripts/bench_stereo.py``); float32
    otherwise. The sums and the minima are vectorised loops over ``d``; the two
    distance-transform passes, recurrences over ``d``, run the four messages' chains interleaved, which
    the CPU overlaps.
    """
    H, W, D = C.shape
    T = start.dtype.type
    big = start[0]
    s = T(s)
    for t in range(iterations):
        for y in prange(H):
            o = np.empty((4, D), start.dtype)
            for x in range((y + t) % 2, W, 2):
                c, up, dn, lf, rt = C[y, x], M[0, y, x], M[1, y, x], M[2, y, x], M[3, y, x]
                m0 = m1 = m2 = m3 = big
                for d in range(D):
                    u, v, w, z = T(up[d]), T(dn[d]), T(lf[d]), T(rt[d])
                    # (each sum cast back: numba widens int32 + int32 to int64, half the vector width)
                    tot = T(T(T(T(c[d]) + u) + T(v + w)) + z)
                    # leave out what the receiver sent: below sent dn, above up, right rt, left lf
                    h0, h1, h2, h3 = T(tot - v), T(tot - u), T(tot - z), T(tot - w)
                    o[0, d], o[1, d], o[2, d], o[3, d] = h0, h1, h2, h3
                    m0, m1, m2, m3 = min(m0, h0), min(m1, h1), min(m2, h2), min(m3, h3)
                a0 = a1 = a2 = a3 = big
                for d in range(D):
                    a0, a1 = min(o[0, d], T(a0 + s)), min(o[1, d], T(a1 + s))
                    a2, a3 = min(o[2, d], T(a2 + s)), min(o[3, d], T(a3 + s))
                    o[0, d], o[1, d], o[2, d], o[3, d] = a0, a1, a2, a3
                a0 = a1 = a2 = a3 = big
                for d in range(D - 1, -1, -1):
                    a0, a1 = min(o[0, d], T(a0 + s)), min(o[1, d], T(a1 + s))
                    a2, a3 = min(o[2, d], T(a2 + s)), min(o[3, d], T(a3 + s))
                    o[0, d], o[1, d], o[2, d], o[3, d] = a0, a1, a2, a3
                # the receiver stores the message capped at min h + K and normalised (a missing
                # neighbour's K is unused): from above (k = 0), below (1), the left (2), the right (3);
                # uint16 messages hold the integer values exactly (see bp_optimise)
                if y + 1 < H:
                    _send(o[0], m0, T(m0 + T(Kv[y, x])), M[0, y + 1, x])
                if y > 0:
                    _send(o[1], m1, T(m1 + T(Kv[y - 1, x])), M[1, y - 1, x])
                if x + 1 < W:
                    _send(o[2], m2, T(m2 + T(Kh[y, x])), M[2, y, x + 1])
                if x > 0:
                    _send(o[3], m3, T(m3 + T(Kh[y, x - 1])), M[3, y, x - 1])


@njit(cache=True, inline="always")
def _send(a, m, cap, dst):
    """``dst = min(a, cap) - m`` in ``dst``'s type (a vectorised loop)."""
    T, A = dst.dtype.type, a.dtype.type
    for d in range(a.shape[0]):
        dst[d] = T(A(min(a[d], cap) - m))


@njit(cache=True, parallel=True)
def _as_float32(C):
    """A (H, W, D) volume of any number type as float32, in parallel (numpy's astype runs on one core)."""
    H, W, D = C.shape
    out = np.empty((H, W, D), np.float32)
    for y in prange(H):
        for x in range(W):
            for d in range(D):
                out[y, x, d] = C[y, x, d]
    return out


@njit(cache=True, parallel=True)
def _downsample_costs(C, out):
    """Data costs of the next coarser level: sums over 2x2 blocks (odd sizes: the last block is smaller).

    ``out`` (ceil(H / 2), ceil(W / 2), D), zeros: int32 for 8- and 16-bit integer costs (exact while
    :func:`bp_optimise`'s bound holds: at five levels the sums stay below 2^25), else float32.
    """
    H, W, D = C.shape
    h, w = out.shape[:2]
    for y in prange(h):
        for x in range(w):
            for yy in range(2 * y, min(2 * y + 2, H)):
                for xx in range(2 * x, min(2 * x + 2, W)):
                    for d in range(D):
                        out[y, x, d] += C[yy, xx, d]
    return out


@njit(cache=True, parallel=True)
def _upsample_messages(Mc, M):
    """Messages ``M`` (4, H, W, D) of a finer level initialised from the parents' ``Mc`` (FH 2006, sec. 4)."""
    H, W = M.shape[1], M.shape[2]
    for y in prange(H):
        for x in range(W):
            for k in range(4):
                M[k, y, x, :] = Mc[k, y // 2, x // 2, :]
    return M


@njit(cache=True, parallel=True)
def _beliefs_argmin(C, M, start):
    """Label (H, W) int32 minimising each pixel's belief, the belief there, and the parabola offset.

    The beliefs are summed in ``start``'s type (as :func:`_bp_iterations`). Ties go to the smaller
    label; the sums and the argmin (:func:`~mvrecon.kernels.wta.winner`) are vectorised loops over ``d``.
    """
    T = start.dtype.type
    H, W, D = C.shape
    lab = np.empty((H, W), np.int32)
    best = np.empty((H, W), np.float32)
    off = np.zeros((H, W), np.float32)
    for y in prange(H):
        b = np.empty(D, start.dtype)
        for x in range(W):
            c, m0, m1, m2, m3 = C[y, x], M[0, y, x], M[1, y, x], M[2, y, x], M[3, y, x]
            for d in range(D):
                b[d] = T(T(T(T(c[d]) + T(m0[d])) + T(T(m1[d]) + T(m2[d]))) + T(m3[d]))
            k, bk = winner(b)
            k = min(k, D - 1)  # all-NaN beliefs (infinite float costs): winner finds no index
            lab[y, x] = k
            best[y, x] = bk
            if 0 < k < D - 1:
                den = b[k - 1] - 2 * bk + b[k + 1]
                if den > 0:
                    off[y, x] = 0.5 * (b[k - 1] - b[k + 1]) / den
    return lab, best, off


def edge_truncations(guide: np.ndarray, s: float, K: float, edge: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Truncations ``K_pq`` (H, W) float32 of the horizontal and the vertical edges of the grid.

    ``K / (1 + |I_p - I_q| / edge)``, at least ``s``: the large-jump penalty drops across intensity
    steps of ``edge`` (grey in [0, 1]), where depth discontinuities are likely, as SGM's ``P2``.
    The last column's horizontal and the last row's vertical entries are unused.
    """
    g = np.asarray(guide, np.float32)
    Kh = np.full(g.shape, K, np.float32)
    Kv = np.full(g.shape, K, np.float32)
    Kh[:, :-1] = K / (1.0 + np.abs(np.diff(g, axis=1)) / edge)
    Kv[:-1, :] = K / (1.0 + np.abs(np.diff(g, axis=0)) / edge)
    return np.maximum(Kh, s), np.maximum(Kv, s)


def _guide_down(g: np.ndarray) -> np.ndarray:
    """2x2 block means of a grey image (odd sizes: the last block is smaller)."""
    H, W = g.shape
    p = np.pad(g, ((0, H % 2), (0, W % 2)), mode="edge")
    return 0.25 * (p[0::2, 0::2] + p[1::2, 0::2] + p[0::2, 1::2] + p[1::2, 1::2])


def bp_optimise(
    C: np.ndarray,
    guide: np.ndarray,
    s: float,
    K: float,
    *,
    iterations: int = 8,
    levels: int = 5,
    edge: float = 0.05,
    fine_iterations: int | None = None,
    alloc=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coarse-to-fine min-sum belief propagation on a cost volume (Felzenszwalb & Huttenlocher 2006).

    Parameters
    ----------
    C : (H, W, D) array
        Data costs (converted to float32).
    guide : (H, W) array
        Grey image in [0, 1] where the truncation drops at edges (:func:`edge_truncations`).
    s, K : float
        Slope and truncation of the truncated-linear discontinuity cost, in the units of ``C``.
    iterations : int
        Checkerboard iterations per pyramid level.
    fine_iterations : int, optional
        Iterations at full resolution when there are coarser levels (default a quarter of
        ``iterations``, at least 1; the half-resolution level runs half of ``iterations``): the
        coarse levels have already spread the information, and a round at full resolution costs
        four times one at half size (on teddy, 8 / 4 / 2 rounds give the error of 8 everywhere).
    levels : int
        Pyramid levels (1: plain loopy BP on the full grid); capped where a level would be one pixel.
    edge : float
        Grey step that halves the truncation.
    alloc : callable, optional
        ``alloc(name, shape, dtype)`` for the message volumes (a matcher's reused buffers save the
        page faults of fresh ones; default: new arrays).

    Returns
    -------
    labels : (H, W) int32
        The disparity minimising each pixel's belief.
    belief : (H, W) float32
        That belief (lower: more certain); the right view's claims use it.
    offset : (H, W) float32
        Sub-pixel offset in (-0.5, 0.5) from the parabola through the beliefs (0 at the range ends).

    References
    ----------
    P. F. Felzenszwalb and D. P. Huttenlocher, "Efficient Belief Propagation for Early Vision", IJCV 70(1), 2006.
    """
    C = np.asarray(C)
    if C.ndim != 3:
        raise InputError(f"belief propagation needs a (H, W, D) cost volume (got shape {C.shape})")
    if s < 0 or K < s:
        raise InputError(f"BP needs 0 <= slope <= truncation (got {s}, {K})")
    # integer costs and penalties: every message is an integer in [0, max K], held exactly in uint16
    # (half the memory traffic of float32), computed in int32 for 8- and 16-bit costs, else in
    # float32 (exact below 2^24)
    exact = C.dtype.kind in "ui" and float(s).is_integer() and float(K).is_integer() and K < 2**16
    mtype = np.uint16 if exact else np.float32
    # int32 while the coarsest level's block sums plus four messages stay below the minima's start
    # (2^30): any 8- or 16-bit costs at the default five levels (256 x 65535 + 4 K < 2^25)
    small = (
        exact
        and C.dtype.itemsize <= 2
        and 4 ** (max(levels, 1) - 1) * max(-int(np.iinfo(C.dtype).min), int(np.iinfo(C.dtype).max)) + 4 * int(K)
        < 2**30
    )
    start = np.array([2**30], np.int32) if small else np.array([1e30], np.float32)
    if not exact and (C.dtype != np.float32 or not C.flags.c_contiguous):
        C = _as_float32(np.ascontiguousarray(C))
    C = np.ascontiguousarray(C)
    pyramid, guides = [C], [np.asarray(guide, np.float32)]
    while len(pyramid) < levels and min(pyramid[-1].shape[:2]) > 1:
        H, W, D = pyramid[-1].shape
        coarse = np.zeros(((H + 1) // 2, (W + 1) // 2, D), np.int32 if small else np.float32)
        pyramid.append(_downsample_costs(pyramid[-1], coarse))
        guides.append(_guide_down(guides[-1]))
    M = None
    alloc = alloc or (lambda name, shape, dtype: np.empty(shape, dtype))
    if fine_iterations is None:
        fine_iterations = max(1, iterations // 4) if len(pyramid) > 1 else iterations
    for lv, Cl, gl in zip(range(len(pyramid) - 1, -1, -1), pyramid[::-1], guides[::-1], strict=True):
        h, w, D = Cl.shape
        Mf = alloc(f"bp messages {lv}", (4, h, w, D), mtype)
        if M is None:
            Mf[...] = 0
        else:
            _upsample_messages(M, Mf)
        M = Mf
        Kh, Kv = edge_truncations(gl, s, K, edge)
        if exact:
            Kh, Kv = np.round(Kh), np.round(Kv)
        # halved towards full resolution, where a round costs the most: 8, ..., 8, 4 at half size, 2
        n = fine_iterations if lv == 0 else (max(1, iterations // 2) if lv == 1 else iterations)
        _bp_iterations(Cl, M, Kh, Kv, np.float32(s), int(n), start)
    return _beliefs_argmin(C, M, start)


def bp_energy(C: np.ndarray, labels: np.ndarray, Kh: np.ndarray, Kv: np.ndarray, s: float) -> float:
    """The energy ``sum C(p, f_p) + sum min(s |f_p - f_q|, K_pq)`` of a labelling (H, W) on the 4-grid."""
    f = np.asarray(labels, np.int64)
    H, W = f.shape
    data = np.take_along_axis(np.asarray(C, np.float64), f[..., None], axis=2).sum()
    dh = np.minimum(s * np.abs(np.diff(f, axis=1)), Kh[:, :-1]).sum()
    dv = np.minimum(s * np.abs(np.diff(f, axis=0)), Kv[:-1, :]).sum()
    return float(data + dh + dv)
