"""The global stereo optimisers (bp, graphcut, cooperative) against exact minima and synthetic pairs."""

import itertools

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

import mvrecon as mv
from mvrecon.errors import MemoryLimitError
from mvrecon.evaluate.stereo import nonoccluded_mask
from mvrecon.scenes import random_dot_pair
from mvrecon.stereo import match
from mvrecon.stereo.bp import bp_energy, bp_optimise, edge_truncations
from mvrecon.stereo.cooperative import cooperative_optimise
from mvrecon.stereo.graphcut import expansion_energy, graphcut_optimise
from mvrecon.stereo.refine import right_claims

GLOBAL = ["bp", "graphcut", "cooperative"]


def _chain_minimum(C, Kh, s):
    """Exact minimum of the chain energy by dynamic programming (Viterbi) over one scanline."""
    D = C.shape[2]
    t = np.abs(np.arange(D)[:, None] - np.arange(D)[None, :])
    acc = C[0, 0].astype(np.float64)
    for x in range(1, C.shape[1]):
        acc = C[0, x] + np.min(acc[:, None] + np.minimum(s * t, Kh[0, x - 1]), axis=0)
    return acc.min()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bp_is_exact_on_a_chain(seed):
    rng = np.random.default_rng(seed)
    W, D = 25, 7
    C = (3 * rng.random((1, W, D))).astype(np.float32)
    guide = rng.random((1, W)).astype(np.float32)
    s, K = 0.6, 2.0
    Kh, Kv = edge_truncations(guide, s, K)
    # a chain is a tree: after W rounds the beliefs are the min-marginals, their argmin the minimum
    lab, _, _ = bp_optimise(C, guide, s, K, iterations=2 * W, levels=1)
    assert bp_energy(C, lab, Kh, Kv, s) == pytest.approx(_chain_minimum(C, Kh, s), rel=1e-6)
    # too few rounds: information has not crossed the chain (the test can tell)
    short, _, _ = bp_optimise(C, guide, s, K, iterations=1, levels=1)
    assert bp_energy(C, short, Kh, Kv, s) >= bp_energy(C, lab, Kh, Kv, s)


def test_bp_coarse_to_fine_lowers_the_energy_of_few_rounds():
    rng = np.random.default_rng(3)
    C = (3 * rng.random((24, 32, 6))).astype(np.float32)
    guide = np.zeros((24, 32), np.float32)
    s, K = 0.5, 1.5
    Kh, Kv = edge_truncations(guide, s, K)
    # the same three rounds at full resolution, with and without the coarser levels before them
    e = {
        lv: bp_energy(C, bp_optimise(C, guide, s, K, iterations=6, levels=lv, fine_iterations=3)[0], Kh, Kv, s)
        for lv in (1, 4)
    }
    wta = bp_energy(C, C.argmin(axis=2), Kh, Kv, s)
    assert e[4] < e[1] < wta, (e, wta)


@pytest.mark.parametrize(
    "dtype, lo, hi, s, K",
    [(np.uint8, 0, 255, 12, 60), (np.uint16, 0, 20000, 900, 4500), (np.int16, -3000, 3000, 150, 700)],
)
def test_bp_integer_messages_match_the_float_ones(dtype, lo, hi, s, K):
    """int32 arithmetic and uint16 messages (8- and 16-bit costs, signed too; the coarse levels' sums of
    large 16-bit costs) give what float32 gives, exact below 2^24."""
    rng = np.random.default_rng(11)
    C = rng.integers(lo, hi, (20, 26, 9)).astype(dtype)
    guide = np.zeros((20, 26), np.float32)  # uniform truncation: no rounding of K_pq in either path
    exact = bp_optimise(C, guide, s, K)  # integer costs and penalties: uint16 messages
    ref = bp_optimise(C.astype(np.float32), guide, float(s), float(K))  # float32 messages
    for a, b in zip(exact, ref, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("s, K", [(0.5, 1.0), (1.0, 1.0)])  # truncated linear; Potts (s = K)
def test_graphcut_expansions_never_raise_the_energy_and_reach_the_bound(s, K):
    rng = np.random.default_rng(4)
    H, W, D = 3, 3, 3
    C = 3 * rng.random((H, W, D))
    Kh, Kv = edge_truncations(rng.random((H, W)).astype(np.float32), s, K)
    energies = []
    f = graphcut_optimise(C, Kh, Kv, s, cycles=5, energies=energies)
    assert np.all(np.diff(energies) <= 1e-12) and energies[-1] < energies[0]
    best = min(
        expansion_energy(C, np.array(lab).reshape(H, W), Kh, Kv, s) for lab in itertools.product(range(D), repeat=9)
    )
    # BVZ 2001 theorem 6.1: within 2 max V / min V of the optimum; on this tiny grid it is the optimum
    c = Kh.max() / min(s, Kh.min(), Kv.min()) if s < K else 1.0
    e = expansion_energy(C, f, Kh, Kv, s)
    assert best <= e <= 2 * c * best
    assert e == pytest.approx(best, rel=1e-9)


def test_graphcut_expansion_beats_winner_take_all_on_a_noisy_step():
    rng = np.random.default_rng(5)
    H, W, D = 12, 16, 5
    truth = np.where(np.arange(W) < 8, 1, 3)[None].repeat(H, 0)
    C = rng.random((H, W, D))
    C[np.arange(H)[:, None], np.arange(W)[None], truth] -= 0.6  # the true label is better on average
    Kh, Kv = edge_truncations(np.zeros((H, W), np.float32), 0.4, 0.8)
    f = graphcut_optimise(C, Kh, Kv, 0.4)
    assert (f == truth).mean() > 0.95 > (C.argmin(axis=2) == truth).mean()


def test_cooperative_inhibition_keeps_one_match_per_line_of_sight():
    rng = np.random.default_rng(6)
    C = rng.random((10, 20, 6)).astype(np.float32)
    C[:, :, 2] -= 0.5  # a plane at d = 2, hidden in the noise of single pixels
    lab, score, off = cooperative_optimise(C, 1.0, iterations=8)
    # measured 0.915 against the winner-take-all's 0.695
    assert (lab == 2).mean() > 0.85 and (C.argmin(axis=2) == 2).mean() < 0.75
    assert np.all(np.abs(off) <= 0.5) and np.all(score < 0)


def test_right_claims_keep_the_best_left_pixel():
    labels = np.array([[0, 1, 1, 2]], np.int32)  # x = 1 and x = 2 -> right pixels 0 and 1; x = 3 -> 1
    score = np.array([[5.0, 1.0, 3.0, 2.0]], np.float32)
    dr = right_claims(labels, score, np.zeros_like(score))
    # right 0: x = 0 (5) and x = 1 (1) claim it, x = 1 wins; right 1: x = 2 (3) loses to x = 3 (2)
    assert dr.tolist() == [[1.0, 2.0, np.inf, np.inf]]


@pytest.fixture(scope="module")
def dots():
    left, right, dl, _, _ = random_dot_pair(seed=3)
    return left, right, dl


@pytest.mark.parametrize("method", GLOBAL)
def test_random_dot_stereogram_recovered(dots, method):
    left, right, gt = dots
    d = match(left, right, 20, method)
    vis = nonoccluded_mask(gt) & np.isfinite(d)
    vis[:, :20] = False
    err = np.abs(d - gt)[vis]
    # measured 0.991-0.992 within half a pixel, 99 % of the visible pixels kept
    assert (err <= 0.5).mean() > 0.97, (method, (err <= 0.5).mean())
    assert np.isfinite(d)[nonoccluded_mask(gt)].mean() > 0.9
    occluded = ~nonoccluded_mask(gt)
    occluded[:, :20] = False
    dense = match(left, right, 20, method, fill_holes=True)
    assert np.isfinite(dense).all() and np.median(dense[occluded]) == pytest.approx(4, abs=0.5)


def _slanted_pair():
    rng = np.random.default_rng(0)
    H, W = 60, 200
    tex = gaussian_filter(rng.random((H, W + 40)).astype(np.float32), 1.0)
    xs = np.arange(W, dtype=float)
    disp = 5 + 6 * xs / W
    left = np.stack([np.interp(xs + 20, np.arange(W + 40), tex[y]) for y in range(H)]).astype(np.float32)
    right = np.stack([np.interp(xs + 20 + np.interp(xs, xs - disp, disp), np.arange(W + 40), tex[y]) for y in range(H)])
    return left, right.astype(np.float32), np.tile(disp, (H, 1)).astype(np.float32)


@pytest.mark.parametrize("method, limit", [("bp", 0.35), ("graphcut", 0.35), ("cooperative", 0.35)])
def test_slanted_plane_within_error(method, limit):
    left, right, gt = _slanted_pair()
    d = match(left, right, 16, method, fill_holes=True)
    inner = np.s_[5:-5, 30:-10]
    err = np.abs(d - gt)[inner]
    # fronto-parallel labels plus the parabola: mean error well under half a pixel, no gross errors
    assert err.mean() < limit and (err > 1).mean() < 0.01, (method, err.mean(), (err > 1).mean())


@pytest.mark.parametrize("method", GLOBAL)
def test_same_options_and_memory_guard(method, monkeypatch):
    a = np.random.default_rng(10).random((20, 30)).astype(np.float32)
    for D in (1, 2, 3):
        d = match(a, a, D, method, fill_holes=True)
        assert np.isfinite(d).all() and np.all(np.abs(d) <= 0.5), D  # same image: d = 0
    d = match(a, a, 5, method, cost="census", window=5, aggregation="guided", iterations=2, fill_holes=True)
    assert np.all(np.abs(d) <= 0.5)
    with pytest.raises(mv.InputError, match="iterations"):
        match(a, a, 5, method, iterations=0)
    monkeypatch.setenv("MVRECON_MEMORY_LIMIT", "1000000")
    with pytest.raises(MemoryLimitError, match="stereo cost volume"):
        match(np.zeros((400, 400), np.float32), np.zeros((400, 400), np.float32), 64, method)


def test_cli_stereo_global_methods(tmp_path, dots):
    import subprocess
    import sys

    from mvrecon.io.images import read_pfm

    left, right, gt = dots
    paths = []
    for name, img in (("l.png", left), ("r.png", right)):
        p = tmp_path / name
        from PIL import Image

        Image.fromarray((img * 255).astype(np.uint8)).save(p)
        paths.append(str(p))
    run = [sys.executable, "-m", "mvrecon.cli", "stereo", *paths, "--max-disp", "20"]
    out = tmp_path / "d.pfm"
    r = subprocess.run([*run, "--method", "bp", "--iterations", "4", "--P2", "2", "-o", str(out)], capture_output=True)
    assert r.returncode == 0, r.stderr.decode()
    d = read_pfm(out)
    assert (np.abs(d - gt)[np.isfinite(d)] <= 1).mean() > 0.95
    # an option of another method: one line, exit 2
    bad = [*run, "--method", "cooperative", "--P1", "1", "-o", str(tmp_path / "e.pfm")]
    r = subprocess.run(bad, capture_output=True)
    err = r.stderr.decode().strip()
    assert r.returncode == 2 and "--P1 does not apply to method cooperative" in err and "\n" not in err
    zero = [*run, "--method", "bp", "--iterations", "0", "-o", str(tmp_path / "f.pfm")]
    r = subprocess.run(zero, capture_output=True)
    err = r.stderr.decode().strip()
    assert r.returncode == 2 and "Traceback" not in err and "iterations" in err.splitlines()[-1]
