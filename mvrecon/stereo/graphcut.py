"""Graph-cut stereo: alpha-expansion (Boykov, Veksler & Zabih 2001) with PyMaxflow.

The energy is BP's (:mod:`mvrecon.stereo.bp`): ``E(f) = sum_p C(p, f_p) + sum_pq V_pq(f_p, f_q)`` on
the 4-connected grid, with the truncated-linear ``V_pq = min(s |f_p - f_q|, K_pq)`` (``s = K``: the
Potts model ``K_pq [f_p != f_q]``). Both are metrics, so each expansion move (every pixel keeps its
label or takes ``alpha``) is a binary problem that is submodular (the triangle inequality), and one
minimum cut solves it exactly; a cycle tries every ``alpha``. The local minimum is within a factor
``2 max V / min V`` (of non-zero V) of the global one (BVZ 2001, theorem 6.1); the energy never increases.

Binary variable ``x_p = 1``: pixel ``p`` takes ``alpha``. The pairwise term ``E(x_p, x_q)`` with
``E00 = V(f_p, f_q)``, ``E01 = V(f_p, alpha)``, ``E10 = V(alpha, f_q)``, ``E11 = 0`` becomes
``E00 + (E10 - E00) x_p + (E11 - E10) x_q + (E01 + E10 - E00 - E11) (1 - x_p) x_q`` (Kolmogorov &
Zabih 2004): unary terms and one edge ``p -> q``, built for all pixels at once with numpy.

The max-flow library is PyMaxflow (PyPI ``PyMaxflow``): a maintained wrapper of Boykov &
Kolmogorov's max-flow code with vectorised grid construction (``add_grid_edges`` /
``add_grid_tedges``), wheels for every platform, no compiler needed; gco-wrapper would bring the
same algorithm but with its own (Potts / general-matrix) energies and fewer wheels.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["expansion_energy", "graphcut_optimise"]


def _pair_cost(a: np.ndarray, b: np.ndarray, s: float, K: np.ndarray) -> np.ndarray:
    return np.minimum(s * np.abs(a - b), K)


def expansion_energy(C: np.ndarray, f: np.ndarray, Kh: np.ndarray, Kv: np.ndarray, s: float) -> float:
    """``sum C(p, f_p) + sum min(s |f_p - f_q|, K_pq)`` of a labelling ``f`` (H, W) on the 4-grid."""
    f = np.asarray(f, np.int64)
    data = np.take_along_axis(C, f[..., None], axis=2).sum(dtype=np.float64)
    dh = _pair_cost(f[:, 1:], f[:, :-1], s, Kh[:, :-1]).sum(dtype=np.float64)
    dv = _pair_cost(f[1:], f[:-1], s, Kv[:-1]).sum(dtype=np.float64)
    return float(data + dh + dv)


def _add_unary(src: np.ndarray, snk: np.ndarray, u: np.ndarray, where) -> None:
    """Add the linear term ``u x`` to the terminal capacities: ``x = 1`` (sink side) pays ``src``."""
    src[where] += np.maximum(u, 0)
    snk[where] += np.maximum(-u, 0)  # a negative cost of 1 is a positive cost of 0 (plus a constant)


def _expand(C: np.ndarray, f: np.ndarray, alpha: int, Kh: np.ndarray, Kv: np.ndarray, s: float) -> np.ndarray:
    """The labelling after the best alpha-expansion of ``f`` (one minimum cut)."""
    import maxflow

    H, W, _ = C.shape
    g = maxflow.Graph[float]()
    nodes = g.add_grid_nodes((H, W))
    src = C[:, :, alpha].astype(np.float64)  # x = 1: the cost of alpha
    snk = np.take_along_axis(C, f[..., None], axis=2)[..., 0].astype(np.float64)  # x = 0: keep f
    # pixels already labelled alpha: the same cost either way (their E00 = E10, E01 = E11 below)
    for axis, K, struct in ((1, Kh[:, :-1], [[0, 0, 0], [0, 0, 1], [0, 0, 0]]), (0, Kv[:-1], None)):
        p = (np.s_[:, :-1], np.s_[:, 1:]) if axis == 1 else (np.s_[:-1], np.s_[1:])
        fp, fq = f[p[0]], f[p[1]]
        e00 = _pair_cost(fp, fq, s, K)
        e01 = _pair_cost(fp, alpha, s, K)
        e10 = _pair_cost(alpha, fq, s, K)
        _add_unary(src, snk, e10 - e00, p[0])
        _add_unary(src, snk, -e10, p[1])
        w = np.zeros((H, W))
        w[p[0]] = np.maximum(e01 + e10 - e00, 0)  # >= 0 for a metric; the clip absorbs rounding
        structure = np.array(struct if struct is not None else [[0, 0, 0], [0, 0, 0], [0, 1, 0]])
        g.add_grid_edges(nodes, weights=w, structure=structure, symmetric=False)
    g.add_grid_tedges(nodes, src, snk)
    g.maxflow()
    take = g.get_grid_segments(nodes)  # True: sink side, x = 1
    return np.where(take, alpha, f).astype(f.dtype)


def graphcut_optimise(
    C: np.ndarray,
    Kh: np.ndarray,
    Kv: np.ndarray,
    s: float,
    *,
    cycles: int = 2,
    init: np.ndarray | None = None,
    energies: list | None = None,
) -> np.ndarray:
    """Alpha-expansion on a cost volume with truncated-linear (or Potts) smoothness.

    Parameters
    ----------
    C : (H, W, D) array
        Data costs (float64 inside: the cut's capacities).
    Kh, Kv : (H, W) arrays
        Truncations of the horizontal edges (y, x)-(y, x + 1) and vertical edges (y, x)-(y + 1, x)
        (:func:`mvrecon.stereo.bp.edge_truncations`); ``s >= max K`` gives the Potts model.
    s : float
        Slope per unit of disparity change.
    cycles : int
        Passes over every label ``alpha``; stops early when a cycle changes nothing.
    init : (H, W) int array, optional
        Starting labelling (default: the winner-take-all of ``C``).
    energies : list, optional
        Receives the energy before the first and after every expansion.

    Returns
    -------
    (H, W) int32 labelling: a local minimum with respect to expansion moves (after enough cycles).

    References
    ----------
    Y. Boykov, O. Veksler and R. Zabih, "Fast Approximate Energy Minimization via Graph Cuts", PAMI 23(11), 2001.
    V. Kolmogorov and R. Zabih, "What Energy Functions Can Be Minimized via Graph Cuts?", PAMI 26(2), 2004.
    """
    C = np.asarray(C, np.float64)
    if C.ndim != 3:
        raise InputError(f"graph cuts need a (H, W, D) cost volume (got shape {C.shape})")
    if s < 0:
        raise InputError(f"graph cuts need a slope >= 0 (got {s})")
    Kh, Kv = np.asarray(Kh, np.float64), np.asarray(Kv, np.float64)
    f = (np.argmin(C, axis=2) if init is None else np.asarray(init)).astype(np.int32)
    D = C.shape[2]
    e = expansion_energy(C, f, Kh, Kv, s)
    if energies is not None:
        energies.append(e)
    for _ in range(cycles):
        changed = False
        for alpha in range(D):
            g = _expand(C, f, alpha, Kh, Kv, s)
            e_new = expansion_energy(C, g, Kh, Kv, s)
            if e_new < e - 1e-9 * max(1.0, abs(e)):  # keep only strict improvements (rounding of the capacities)
                f, e, changed = g, e_new, True
            if energies is not None:
                energies.append(e)
        if not changed:
            break
    return f
