"""Cooperative stereo (Zitnick & Kanade 2000): local support and uniqueness inhibition in the disparity volume.

Match values ``L(y, x, d)`` start from the matching costs, ``L0 = exp(-C / sigma)``, and are iterated:

- support: ``S_n = sum`` of ``L_n`` over a 3-D box ``Phi`` around ``(y, x, d)`` (continuity: neighbouring
  pixels at similar disparities support each other);
- inhibition: ``R_n = (S_n / sum_{Psi} S_n)^alpha`` where ``Psi`` holds every element on the two lines
  of sight through ``(y, x, d)``: the left pixel's disparities ``(y, x, .)`` and the right pixel's
  ``(y, x - d + d', d')`` (uniqueness: one match per pixel in either view);
- ``L_{n+1} = L0 R_n``: the initial values keep the result tied to the images.

After the iterations each pixel takes the disparity of its largest match value; the right view's
claims (its best left match per right pixel) feed the shared left-right check.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["cooperative_optimise"]


@njit(cache=True, parallel=True)
def _support(L, r, rd, tmp, out):
    """``out`` = sums of ``L`` (H, W, D) over (2r+1) x (2r+1) x (2rd+1) boxes, clipped at the borders."""
    H, W, D = L.shape
    for y in prange(H):  # along d, then along x, per row
        a = np.empty((W, D), np.float32)
        for x in range(W):
            acc = np.float32(0.0)
            for d in range(min(rd, D)):
                acc += L[y, x, d]
            for d in range(D):
                if d + rd < D:
                    acc += L[y, x, d + rd]
                a[x, d] = acc
                if d - rd >= 0:
                    acc -= L[y, x, d - rd]
        for d in range(D):
            acc = np.float32(0.0)
            for x in range(min(r, W)):
                acc += a[x, d]
            for x in range(W):
                if x + r < W:
                    acc += a[x + r, d]
                tmp[y, x, d] = acc
                if x - r >= 0:
                    acc -= a[x - r, d]
    for x in prange(W):  # along y, per column
        col = np.empty(D, np.float32)
        for d in range(D):
            col[d] = 0.0
        for y in range(min(r, H)):
            for d in range(D):
                col[d] += tmp[y, x, d]
        for y in range(H):
            if y + r < H:
                for d in range(D):
                    col[d] += tmp[y + r, x, d]
            for d in range(D):
                out[y, x, d] = col[d]
            if y - r >= 0:
                for d in range(D):
                    col[d] -= tmp[y - r, x, d]


@njit(cache=True, parallel=True)
def _inhibit(L0, S, alpha, out):
    """``out = L0 (S / sum over both lines of sight of S)^alpha``."""
    H, W, D = S.shape
    for y in prange(H):
        right = np.zeros(W + D, np.float32)  # index x - d + D - 1: the right pixel x - d
        for x in range(W):
            for d in range(D):
                right[x - d + D - 1] += S[y, x, d]
        for x in range(W):
            left = np.float32(0.0)
            for d in range(D):
                left += S[y, x, d]
            for d in range(D):
                s = S[y, x, d]
                den = left + right[x - d + D - 1] - s
                out[y, x, d] = L0[y, x, d] * (s / den) ** alpha if den > 0 else 0.0


@njit(cache=True, parallel=True)
def _argmax(L):
    """Label of the largest match value (H, W) int32, that value, and the parabola's offset."""
    H, W, D = L.shape
    lab = np.empty((H, W), np.int32)
    best = np.empty((H, W), np.float32)
    off = np.zeros((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            k = 0
            for d in range(1, D):
                if L[y, x, d] > L[y, x, k]:
                    k = d
            lab[y, x] = k
            best[y, x] = L[y, x, k]
            if 0 < k < D - 1:
                a, b, c = L[y, x, k - 1], L[y, x, k], L[y, x, k + 1]
                den = a - 2 * b + c
                if den < 0:
                    off[y, x] = 0.5 * (a - c) / den
    return lab, best, off


def cooperative_optimise(
    C: np.ndarray, sigma: float, *, iterations: int = 8, radius: int = 2, radius_d: int = 1, alpha: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zitnick & Kanade's cooperative iterations on a cost volume.

    Parameters
    ----------
    C : (H, W, D) array
        Matching costs (lower is better), in any units; ``sigma`` in the same units.
    sigma : float
        Initial match values ``exp(-C / sigma)``.
    iterations : int
        Support-inhibition rounds.
    radius, radius_d : int
        Half-sides of the support box ``Phi`` in x and y (pixels) and in disparity.
    alpha : float
        Inhibition exponent (> 1: the winners of each line of sight sharpen).

    Returns
    -------
    labels : (H, W) int32
        Disparity of each pixel's largest match value.
    score : (H, W) float32
        Minus that value (lower: more certain, as the costs): the right view's claims use it.
    offset : (H, W) float32
        Sub-pixel offset in (-0.5, 0.5) from the parabola through the match values.

    References
    ----------
    C. L. Zitnick and T. Kanade, "A Cooperative Algorithm for Stereo Matching and Occlusion Detection",
    PAMI 22(7), 2000.
    """
    C = np.asarray(C, np.float32)
    L0 = np.exp(-C / np.float32(max(sigma, 1e-12))).astype(np.float32)
    L = L0.copy()
    S = np.empty_like(L0)
    tmp = np.empty_like(L0)
    for _ in range(int(iterations)):
        _support(L, int(radius), int(radius_d), tmp, S)
        _inhibit(L0, S, np.float32(alpha), L)
    lab, best, off = _argmax(L)
    return lab, -best, off
