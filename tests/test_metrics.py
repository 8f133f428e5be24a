"""Trajectory metrics against independent computations: plain per-sample loops calling np.interp row by row (the
reference's own recipe), hand-computed cases, and shape/K = 1 behaviour. See docs/metrics.md."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topotraj.toolkit.eval import metrics as M

# ---------------------------------------------------------------------------------------------------------------
# independent per-sample definitions
# ---------------------------------------------------------------------------------------------------------------


def paper_loop(traj: np.ndarray, traj_ref: np.ndarray, samples: int = 20) -> tuple[float, float, float]:
    """The reference definition written out for one pair: np.linspace, np.interp, np.linalg.norm, np.mean."""
    x1, y1 = traj_ref[-1, :2]
    if abs(y1) > abs(x1):
        v = np.linspace(np.min(traj_ref[:, 1]), np.max(traj_ref[:, 1]), samples)
        a = np.vstack([np.interp(v, traj[:, 1], traj[:, 0]), v]).T
        b = np.vstack([np.interp(v, traj_ref[:, 1], traj_ref[:, 0]), v]).T
    else:
        v = np.linspace(np.min(traj_ref[:, 0]), np.max(traj_ref[:, 0]), samples)
        a = np.vstack([v, np.interp(v, traj[:, 0], traj[:, 1])]).T
        b = np.vstack([v, np.interp(v, traj_ref[:, 0], traj_ref[:, 1])]).T
    d = np.linalg.norm(a - b, axis=1)
    return float(np.mean(d)), float(d[-1]), float(np.max(d))


def first_crossing(v: float, c: np.ndarray, f: np.ndarray) -> float:
    """The aligned variant's rule, scalar: walking the curve, the first vertex at v or segment strictly across v."""
    for i in range(len(c)):
        if c[i] == v:
            return float(f[i])
        if i + 1 < len(c) and min(c[i], c[i + 1]) < v < max(c[i], c[i + 1]):
            lo, hi = (i, i + 1) if c[i] < c[i + 1] else (i + 1, i)
            return float(np.interp(v, [c[lo], c[hi]], [f[lo], f[hi]]))  # numpy's segment formula
    return float(f[int(np.argmin(c))] if v < np.min(c) else f[int(np.argmax(c))])


def aligned_loop(traj: np.ndarray, traj_ref: np.ndarray, samples: int = 20) -> tuple[float, float, float]:
    if not (np.isfinite(traj).all() and np.isfinite(traj_ref).all()):
        return math.nan, math.nan, math.nan
    x1, y1 = traj_ref[-1]
    a = 1 if abs(y1) > abs(x1) else 0  # key axis
    c_ref, f_ref, c, f = traj_ref[:, a], traj_ref[:, 1 - a], traj[:, a], traj[:, 1 - a]
    v = np.linspace(c_ref.min(), c_ref.max(), samples)
    if c_ref.max() - c_ref[-1] > c_ref[-1] - c_ref.min():  # GT ends near its least coordinate: walk keys down
        v = v[::-1]
    d = np.array([abs(first_crossing(k, c, f) - first_crossing(k, c_ref, f_ref)) for k in v])
    return float(np.mean(d)), float(d[-1]), float(np.max(d))


def loop_distance(pred: np.ndarray, gt: np.ndarray, variant: str, samples: int = 20) -> np.ndarray:
    """(B, K, 3) [ade, fde, max] by a loop over samples and modes."""
    fn = paper_loop if variant == "paper" else aligned_loop
    return np.array([[fn(pred[b, k], gt[b], samples) for k in range(pred.shape[1])] for b in range(pred.shape[0])])


def directed_hausdorff_loop(a: np.ndarray, b: np.ndarray) -> float:
    return max(min(math.dist(p, q) for q in b) for p in a)


def random_batch(rng: np.random.Generator, batch: int, modes: int, points: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """GT random walks (forward, sideways both ways, constant, tied ends) and predictions near them, some folded."""
    gt = np.cumsum(rng.normal(0.0, 1.5, (batch, points, 2)), axis=1)
    q = batch // 8
    gt[:q, :, 1] = np.abs(gt[:q, :, 1]).cumsum(axis=1)  # forward drives
    gt[q : 2 * q, :, 0] = -np.abs(gt[q : 2 * q, :, 0]).cumsum(axis=1)  # sideways to -x (left turns)
    gt[2 * q : 2 * q + 4] = 0.0  # a vehicle that does not move
    gt[2 * q + 4 : 2 * q + 10, -1, 0] = gt[2 * q + 4 : 2 * q + 10, -1, 1]  # |y1| == |x1|
    gt[2 * q + 10 : 2 * q + 14, -1, 0] = -gt[2 * q + 10 : 2 * q + 14, -1, 1]
    gt[2 * q + 14 : 2 * q + 20] = np.round(gt[2 * q + 14 : 2 * q + 20])  # ties and duplicate coordinates
    pred = gt[:, None] + rng.normal(0.0, 1.0, (batch, modes, points, 2))
    pred[: batch // 4, 0] = pred[: batch // 4, 0, ::-1]  # folded back: the mode runs towards the origin
    pred[-10:, :, 3:6] = pred[-10:, :, 2:3]  # duplicate points
    pred[-20:-10] = np.round(pred[-20:-10])
    return pred, gt


# ---------------------------------------------------------------------------------------------------------------
# the numpy interp emulation, on its own
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("length", [1, 2, 3, 4, 5, 6, 9, 10, 11, 12, 13, 20, 33])
def test_interp_kernel_is_np_interp_bit_for_bit(length: int) -> None:
    """Row-wise kernel == np.interp row by row on sorted, unsorted, tied, NaN/inf data and keys in any order."""
    rng = np.random.default_rng(length)
    n, S = 120, 23
    for trial in range(8):
        if trial % 4 == 0:
            xp = rng.integers(-4, 5, (n, length)).astype(float)  # many ties and duplicate xp
        else:
            xp = rng.normal(size=(n, length))
        if trial % 2:
            xp = np.sort(xp, axis=1)
        if trial == 5:
            xp[rng.random(xp.shape) < 0.05] = np.nan
            xp[rng.random(xp.shape) < 0.05] = np.inf
        fp = rng.normal(size=(n, length))
        if trial == 6:
            fp[rng.random(fp.shape) < 0.1] = rng.choice([np.inf, -np.inf, np.nan])
        keys = rng.integers(-5, 6, (n, S)).astype(float) if trial % 4 == 0 else rng.normal(0, 1.5, (n, S))
        if trial % 3 == 0:
            keys = np.sort(keys, axis=1)  # ascending, as the metric uses it
        if trial == 7:
            keys[rng.random(keys.shape) < 0.1] = np.nan  # a NaN key must not move numpy's search guess
        hit = rng.random(keys.shape) < 0.3  # keys exactly on xp values
        keys[hit] = np.take_along_axis(xp, rng.integers(0, length, keys.shape), 1)[hit]
        with np.errstate(all="ignore"):
            got = M._resample(keys, xp, fp, 1, "paper")
            want = np.stack([np.interp(k, x, f) for k, x, f in zip(keys, xp, fp)])
        assert np.array_equal(got, want, equal_nan=True), f"trial {trial}"


@pytest.mark.parametrize("length", [2, 3, 5, 10, 17])
def test_first_crossing_kernel_against_scalar_rule(length: int) -> None:
    rng = np.random.default_rng(100 + length)
    n, S = 150, 17
    xp = rng.integers(-4, 5, (n, length)).astype(float)  # folds, ties, flat stretches
    xp[: n // 2] = rng.normal(size=(n // 2, length))
    fp = rng.normal(size=(n, length))
    keys = rng.integers(-5, 6, (n, S)).astype(float)
    keys[::2] = rng.normal(0, 2, (n - n // 2, S))
    got = M._interp_first_crossing(keys, xp, fp)
    want = np.array([[first_crossing(k, c, f) for k in ks] for ks, c, f in zip(keys, xp, fp)])
    assert np.array_equal(got, want)


# ---------------------------------------------------------------------------------------------------------------
# aligned distance
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_paper_variant_is_the_reference_bit_for_bit(dtype: type) -> None:
    rng = np.random.default_rng(7)
    pred, gt = random_batch(rng, 240, 3)
    pred, gt = pred.astype(dtype), gt.astype(dtype)
    want = loop_distance(pred, gt, "paper")
    got = M.aligned_distance(pred, gt, "paper")
    for i, name in enumerate(("ade", "fde", "max")):
        assert np.array_equal(getattr(got, name), want[..., i]), name  # exact, not close


def test_paper_variant_other_sample_counts_and_lengths() -> None:
    rng = np.random.default_rng(8)
    pred, gt = random_batch(rng, 64, 2, points=10)
    pred = pred[:, :, :7]  # prediction shorter than the GT: allowed
    for samples in (1, 2, 5, 37):
        got = M.aligned_distance(pred, gt, "paper", samples=samples)
        want = loop_distance(pred, gt, "paper", samples)
        assert np.array_equal(np.stack(got, -1), want)


def test_aligned_equals_paper_when_both_curves_increase() -> None:
    rng = np.random.default_rng(9)
    B, K, T = 300, 3, 10
    gt = np.zeros((B, T, 2))
    gt[..., 1] = np.cumsum(rng.uniform(0.5, 3.0, (B, T)), axis=1)  # strictly increasing y, y-branch
    gt[..., 0] = rng.normal(0, 1.0, (B, T))
    gt[: B // 3] = gt[: B // 3, :, ::-1]  # strictly increasing x, x-branch (x ends far right)
    pred = gt[:, None] + rng.normal(0, 0.3, (B, K, T, 2))
    axis = (np.abs(gt[:, -1, 1]) > np.abs(gt[:, -1, 0])).astype(int)  # the key axis of each sample
    assert 0 < axis.sum() < B
    rows = np.arange(B)
    gt_key = gt[rows, :, axis]  # (B, T), strictly increasing
    assert np.all(np.diff(gt_key) > 0)
    for k in range(K):  # where noise made a mode fold, give it the GT's key coordinate
        key = pred[rows, k, :, axis]
        pred[rows, k, :, axis] = np.where(np.all(np.diff(key) > 0, axis=1)[:, None], key, gt_key)
    a, p = M.aligned_distance(pred, gt, "aligned"), M.aligned_distance(pred, gt, "paper")
    assert np.array_equal(np.stack(a), np.stack(p))


def test_aligned_variant_against_loop() -> None:
    rng = np.random.default_rng(10)
    pred, gt = random_batch(rng, 200, 3)
    pred[5, 1, 4, 0] = np.nan  # non-finite inputs give NaN in the aligned variant
    got = np.stack(M.aligned_distance(pred, gt, "aligned"), -1)
    want = loop_distance(pred, gt, "aligned")
    assert np.array_equal(got, want, equal_nan=True)  # same formulas, so exact
    assert np.isnan(got[5, 1]).all() and np.isfinite(got[5, 0]).all()


def test_straight_line_offset_by_one_metre() -> None:
    gt = np.zeros((1, 10, 2))
    gt[0, :, 1] = np.arange(10) * 2.4
    pred = gt + np.array([1.0, 0.0])
    for variant in ("paper", "aligned"):
        d = M.aligned_distance(pred, gt, variant)
        assert d.ade.shape == (1,)
        assert (d.ade[0], d.fde[0], d.max[0]) == (1.0, 1.0, 1.0)


def test_left_turn_ending_sideways_paper_versus_aligned() -> None:
    """A left turn ending at x = -8 (|x1| > |y1|: x is the key axis, and it *decreases* along the path).

    The prediction cuts the corner: it is exact except 3 m too far forward at the middle waypoint. np.interp on
    the decreasing x reads only the curves' end values (key -8 is below xp[0] = 0 -> fp[0]; every other key is
    above xp[-1] = -8 -> fp[-1]), where the two curves agree: the paper variant scores the prediction as perfect.
    The aligned variant reads each curve at each x: the error is a triangle of height 3 m over x in [-6, -2].
    With 9 samples (keys -8, -7, ..., 0) the distances are 0 0 0 1.5 3 1.5 0 0 0.
    """
    gt = np.array([[[0, 0], [-2, 2], [-4, 3], [-6, 4], [-8, 4]]], dtype=float)
    pred = gt.copy()
    pred[0, 2, 1] = 6.0
    paper = M.aligned_distance(pred, gt, "paper", samples=9)
    assert (paper.ade[0], paper.fde[0], paper.max[0]) == (0.0, 0.0, 0.0)
    aligned = M.aligned_distance(pred, gt, "aligned", samples=9)
    assert aligned.ade[0] == pytest.approx(6.0 / 9.0) and aligned.max[0] == 3.0 and aligned.fde[0] == 0.0
    # with the reference's 20 samples: a hit (MAX < 2 m) for the paper, a miss for the aligned variant
    assert M.hit_rate_k(pred, None, gt, variant="paper")[0] == 1.0
    assert M.hit_rate_k(pred, None, gt, variant="aligned")[0] == 0.0
    assert M.aligned_distance(pred, gt, "aligned").max[0] == pytest.approx(3.0 * 17.0 / 19.0)


def test_aligned_fde_is_at_the_far_end_of_a_left_turn() -> None:
    """Keys run the way the GT travels, so FDE is the error at the GT's end (x = -8), not at its start (x = 0)."""
    gt = np.array([[[0, 0], [-2, 2], [-4, 3], [-6, 4], [-8, 4]]], dtype=float)
    pred = gt.copy()
    pred[0, -1, 1] = 5.5  # 1.5 m off at the end only
    d = M.aligned_distance(pred, gt, "aligned", samples=5)  # keys 0, -2, -4, -6, -8
    assert d.fde[0] == 1.5 and d.max[0] == 1.5 and d.ade[0] == pytest.approx(0.3)


def test_aligned_folded_back_prediction_uses_first_crossing() -> None:
    """A prediction that drives 6 m forward then turns back to y = 3: each y is read where it is first reached."""
    gt = np.stack([np.zeros(4), np.array([0.0, 2.0, 4.0, 6.0])], -1)[None]
    pred = np.array([[[0.0, 0.0], [1.0, 2.0], [1.0, 6.0], [5.0, 3.0]]])
    d = M.aligned_distance(pred, gt, "aligned", samples=4)  # keys y = 0, 2, 4, 6
    # x at y = 0, 2, 4, 6 on the way out: 0, 1, 1, 1 (the way back, through y = 4 at x = 3, comes later)
    assert (d.ade[0], d.fde[0], d.max[0]) == (0.75, 1.0, 1.0)


def test_shapes_three_and_four_dimensional_and_k1() -> None:
    rng = np.random.default_rng(11)
    pred, gt = random_batch(rng, 40, 3)
    four = M.aligned_distance(pred, gt)
    assert four.ade.shape == four.fde.shape == four.max.shape == (40, 3)
    three = M.aligned_distance(pred[:, 1], gt)
    assert three.ade.shape == (40,)
    assert np.array_equal(np.stack(three), np.stack(four)[:, :, 1])
    k1 = M.aligned_distance(pred[:, :1], gt)
    assert k1.ade.shape == (40, 1)
    assert M.hausdorff(pred, gt).shape == (40, 3) and M.hausdorff(pred[:, 0], gt).shape == (40,)
    empty = M.aligned_distance(np.zeros((0, 2, 10, 2)), np.zeros((0, 10, 2)))
    assert empty.ade.shape == (0, 2)


def test_bad_input_errors() -> None:
    gt = np.zeros((2, 10, 2))
    with pytest.raises(ValueError, match="variant"):
        M.aligned_distance(gt, gt, "nope")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\(B, K, T, 2\)"):
        M.aligned_distance(np.zeros((2, 10)), gt)
    with pytest.raises(ValueError, match="3 samples but the predictions have 2"):
        M.aligned_distance(gt, np.zeros((3, 10, 2)))
    with pytest.raises(ValueError, match="k = 2"):
        M.min_ade_k(gt, None, gt, k=2)
    with pytest.raises(ValueError, match=r"probabilities must be \(B, K\)"):
        M.fde_top(gt, np.ones((2, 2)), gt)
    with pytest.raises(ValueError, match="same length|as many predicted"):
        M.min_ade_pointwise(gt[:, :5], None, gt)
    with pytest.raises(ValueError, match="kind"):
        M.miss_rate(gt, None, gt, kind="mean")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="empty batch"):
        M.summarise(np.zeros((0, 1, 10, 2)), None, np.zeros((0, 10, 2)), "paper")


# ---------------------------------------------------------------------------------------------------------------
# the other metrics, against per-sample loops
# ---------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def batch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(12)
    pred, gt = random_batch(rng, 96, 3)
    pred = gt[:, None] + 0.7 * (pred - gt[:, None])  # errors around the 2 m thresholds
    probs = rng.dirichlet(np.ones(3), 96)
    probs[:5] = 1.0 / 3.0  # ties: the lower mode index ranks first
    return pred, probs, gt


def ranked(probs_row: np.ndarray) -> list[int]:
    return sorted(range(len(probs_row)), key=lambda m: (-probs_row[m], m))


@pytest.mark.parametrize("variant", ["paper", "aligned"])
def test_aligned_metrics_against_loops(batch: tuple[np.ndarray, np.ndarray, np.ndarray], variant: str) -> None:
    pred, probs, gt = batch
    fn = paper_loop if variant == "paper" else aligned_loop
    for k in (1, 2, 3):
        ade, hit, fde = [], [], []
        for b in range(len(gt)):
            top = ranked(probs[b])[:k]
            stats = [fn(pred[b, m], gt[b]) for m in top]
            ade.append(min(s[0] for s in stats))
            hit.append(1.0 if any(s[2] < 2.0 for s in stats) else 0.0)
            fde.append(stats[0][1])
        np.testing.assert_array_equal(M.min_ade_k(pred, probs, gt, k, variant), ade)
        np.testing.assert_array_equal(M.hit_rate_k(pred, probs, gt, k, variant=variant), hit)
        np.testing.assert_array_equal(M.fde_top(pred, probs, gt, variant), fde)


def test_hausdorff_against_loop_and_scipy(batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    pred, _, gt = batch
    got = M.hausdorff(pred, gt)
    want = [
        [max(directed_hausdorff_loop(pred[b, m], gt[b]), directed_hausdorff_loop(gt[b], pred[b, m])) for m in range(3)]
        for b in range(len(gt))
    ]
    np.testing.assert_allclose(got, want, rtol=1e-13)
    try:
        from scipy.spatial.distance import directed_hausdorff
    except ImportError:
        return
    sp = [
        [max(directed_hausdorff(pred[b, m], gt[b])[0], directed_hausdorff(gt[b], pred[b, m])[0]) for m in range(3)]
        for b in range(len(gt))
    ]
    np.testing.assert_allclose(got, sp, rtol=1e-13)


def test_pointwise_metrics_against_loops(batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    pred, probs, gt = batch
    for k in (1, 2, 3):
        ade, fde, miss_end, miss_max = [], [], [], []
        for b in range(len(gt)):
            top = ranked(probs[b])[:k]
            dists = [[math.dist(pred[b, m, t], gt[b, t]) for t in range(gt.shape[1])] for m in top]
            ade.append(min(sum(d) / len(d) for d in dists))
            fde.append(min(d[-1] for d in dists))
            miss_end.append(0.0 if any(d[-1] <= 2.0 for d in dists) else 1.0)
            miss_max.append(0.0 if any(max(d) <= 2.0 for d in dists) else 1.0)
        np.testing.assert_allclose(M.min_ade_pointwise(pred, probs, gt, k), ade, rtol=1e-13)
        np.testing.assert_allclose(M.min_fde_pointwise(pred, probs, gt, k), fde, rtol=1e-13)
        np.testing.assert_array_equal(M.miss_rate(pred, probs, gt, k, kind="endpoint"), miss_end)
        np.testing.assert_array_equal(M.miss_rate(pred, probs, gt, k, kind="max"), miss_max)
        if k == 1:  # the data straddles the threshold
            assert 0.0 < np.mean(miss_end) < 1.0 and 0.0 < np.mean(miss_max) < 1.0


@pytest.mark.parametrize("variant", ["paper", "aligned"])
def test_summarise_keys_and_values(batch: tuple[np.ndarray, np.ndarray, np.ndarray], variant: str) -> None:
    pred, probs, gt = batch
    rows = M.per_sample(pred, probs, gt, variant)
    report = M.summarise(pred, probs, gt, variant)
    ks = (1, 2, 3)
    expected = (
        ["FDE"]
        + [f"{n}_{k}" for k in ks for n in ("minADE", "HitRate")]
        + ["Hausdorff"]
        + [f"{n}_{k}" for k in ks for n in ("minADE_pointwise", "minFDE_pointwise", "MissRate_endpoint", "MissRate_max")]
    )
    assert list(report) == list(rows) == expected
    assert all(v.shape == (len(gt),) for v in rows.values())
    assert report == {key: float(np.mean(v)) for key, v in rows.items()}
    np.testing.assert_array_equal(rows["FDE"], M.fde_top(pred, probs, gt, variant))
    np.testing.assert_array_equal(rows["minADE_2"], M.min_ade_k(pred, probs, gt, 2, variant))
    np.testing.assert_array_equal(rows["HitRate_3"], M.hit_rate_k(pred, probs, gt, 3, variant=variant))
    top = np.array([ranked(p)[0] for p in probs])
    np.testing.assert_array_equal(rows["Hausdorff"], M.hausdorff(pred[np.arange(len(gt)), top], gt))
    np.testing.assert_array_equal(rows["MissRate_max_2"], M.miss_rate(pred, probs, gt, 2, kind="max"))
    # HitRate never falls, minADE never rises, as more modes count
    assert report["HitRate_1"] <= report["HitRate_2"] <= report["HitRate_3"]
    assert report["minADE_1"] >= report["minADE_2"] >= report["minADE_3"]


def test_summarise_with_fewer_modes(batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    pred, probs, gt = batch
    one = M.summarise(pred[:, 0], None, gt, "paper")  # (B, T, 2): K = 1, no probabilities needed
    assert list(one) == [
        "FDE",
        "minADE_1",
        "HitRate_1",
        "Hausdorff",
        "minADE_pointwise_1",
        "minFDE_pointwise_1",
        "MissRate_endpoint_1",
        "MissRate_max_1",
    ]
    assert one == M.summarise(pred[:, :1], probs[:, :1], gt, "paper")
    two = M.summarise(pred[:, :2], probs[:, :2], gt, "aligned")
    assert "minADE_2" in two and "minADE_3" not in two and "MissRate_max_3" not in two
    # probabilities only rank the modes: the same modes reordered with their scores give the same report
    # (rows 5: have no tied scores, which would rank by mode index)
    p, pr, g, perm = pred[5:], probs[5:], gt[5:], [2, 0, 1]
    assert M.summarise(p[:, perm], pr[:, perm], g, "paper") == M.summarise(p, pr, g, "paper")
