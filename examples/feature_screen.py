#!/usr/bin/env python3
"""Fast screening of candidate block features for issue 7 with LightGBM (research only).

The accuracy study (examples/accuracy_study.rs) is the measurement of record; this script is a
quicker loop for asking "is there signal left?" before building a feature into
`vision::features`. It reads the study's block dump and runs the study's own grouped 5-fold CV
(same folds: FNV-1a of frame id / 20; pooled out-of-fold obstacle recall at 95 % grass recall)
over the train + validation frames, never the test frames.

    STUDY_DUMP=/tmp/feat.bin cargo run --release --all-features --example accuracy_study -- \
        --data ../shared/datasets/ycor-dev --subsample 2   # the fourth round: --subsample 4
    pip install lightgbm scikit-learn opencv-python-headless   # not needed by grassd or CI
    python3 examples/feature_screen.py --dump /tmp/feat.bin --data ../shared/datasets/ycor-dev \
        [--only baseline,capacity,frame,tables,spread,patch,channels,labels,blend,prototype,flip,curve,bootstrap,diversity]

The fifth round (channels .. bootstrap) reads the subsample-4 dump, which holds grassd's own
coarse patch (columns FIRST_PATCH..), and also reports the 26 test frames.

Experiments:
- baseline: the block's own 39 features, LightGBM depth 4 x 120 (checks LightGBM agrees
  with grassd's own trees on the same CV);
- capacity: deeper / larger LightGBM models, own features and every dumped column;
- frame: frame-level means of block features as extra features (scene context);
- spread: a rule on the block grid after scoring, s' = s + w * min(mean of the 8 neighbours'
  scores, 0): obstacle evidence spreads to neighbours, grass evidence does not;
- patch: a coarse colour patch around the block (the frame shrunk 8x or 16x, normalised per
  channel by its mean and std + 1, an 8x8 / 12x12 / 6x6 patch around the block centre) as
  extra columns, without and with the spread (grassd builds the 1/16 x 6x6 one:
  `vision::coarse`);
- tables: learned per-pixel evidence tables, p(grass | code) as log-odds summarised per block
  (mean, spread, share > 0), for an RGB colour code (5 bits per channel), 8-neighbour local
  binary patterns at radius 1 and 2, and a joint colour x LBP code. Tables are learned nested
  inside the CV (a block's table never saw its own fold, nor for training rows their own inner
  fold), so their figures are not flattered by leakage.
- channels (fifth round, as all below; own + grassd's patch as the base): one more coarse
  1/16 x 6x6 patch of excess green, Prewitt gradient magnitude, or each tile's intensity std;
- labels: soft labels (cross-entropy on the block's grass fraction), mixed blocks left out
  of training, rows weighted by label purity;
- blend: the trees' logit blended with a logistic regression's;
- prototype: a second tree stage that also sees the block's features minus its frame's
  "grass prototype" (the frame's blocks averaged with weights sigmoid(t * first-stage
  score); nested folds, so no prototype saw its own rows' labels);
- flip: training rows doubled with the patch of the mirrored frame, and scoring each block as
  the mean of its score in the frame and in the mirrored frame (test-time augmentation);
- curve: a learning curve, grouped 5-fold over all 150 frames with each fold's training
  frames thinned at random (nothing is chosen on it, so the test frames may take part);
- bootstrap: frames resampled with replacement, to show how far one figure can be trusted;
- diversity (sixth round's control): other tree models averaged with the base, against the
  network of `examples/cnn_screen.py` (a = 0.5, w = 1; 2026-12-18, 6 min): trees on the patch
  alone 0.457 alone, averaged 0.704; trees on a 3x3 context label 0.706 alone, averaged 0.720;
  deep bagged trees (depth 8, 300 x 0.05, half the features) 0.734 alone, averaged 0.733. None
  comes near the network's 0.746-0.756.

Results (2026-12-16, dump at subsample 2; grassd's own trees on the same folds: 0.685):

| experiment | OOF AUC | OOF obstacle recall @ grass 0.95 |
|---|---|---|
| own, LightGBM depth 4 x 120 | 0.902 | 0.682 |
| own, depth 6 x 150, min hessian 40 | 0.912 | 0.700 |
| own, 63 leaves x 400 at 0.05, bagged | 0.915 | 0.697 |
| every dumped column, 63 leaves x 400 at 0.05, bagged | 0.925 | 0.713 |
| own + frame means of 7 colour features | 0.900 | 0.678 |
| own + colour table | 0.903 | 0.684 |
| own + LBP r1 table | 0.903 | 0.685 |
| own + LBP r2 table | 0.903 | 0.683 |
| own + colour + LBP r1 + r2 tables | 0.904 | 0.688 |
| own + colour + LBP r1 + r2 + joint colour4 x LBP r2 tables | 0.903 | 0.684 |
| own, depth 6 x 150, one-sided neighbour spread w = 0 / 0.5 / 1 | - | 0.700 / 0.712 / 0.717 |

Fourth round (2026-12-18, dump at subsample 4, `--only patch`; own features alone 0.695
without and 0.708 with the spread on this dump):

| experiment | OOF AUC | OOF obstacle recall @ grass 0.95, spread w = 0 / 1 |
|---|---|---|
| own + patch 1/8 x 12x12 | 0.916 | 0.716 / 0.730 |
| own + patch 1/16 x 6x6 (built: `vision::coarse`) | 0.917 | 0.711 / 0.728 |
| own + patch 1/8 x 8x8 | 0.913 | 0.712 / 0.723 |
| own + patch 1/16 x 8x8 | 0.916 | 0.712 / 0.724 |
| own + patch 1/16 x 12x12 | 0.918 | 0.716 / 0.727 |
| own + patch 1/32 x 6x6 | 0.916 | 0.706 / 0.721 |
| own + patch 1/32 x 4x4 | 0.916 | 0.711 / 0.724 |

Capacity saturates near 0.70 and no cheap per-pixel evidence adds more than +0.006: what is
left is not in these statistics (the coarse patch, context the block statistics do not see,
adds +0.016..+0.020). The one lead is spatial: the one-sided spread gains +0.017,
and grassd now does it (`vision::postfilter::NeighbourSpread`, weight 1 in the default model;
see the study's third round and the rule's risk in that module's docs) (see the study's docs on where the threshold comes from).

Fifth round (2026-12-18, same subsample-4 dump, `--only channels,labels,blend,prototype,flip,curve,bootstrap`,
10.5 min on 2 vCPUs). Last column: the 26 test frames at the pooled OOF threshold, with the spread.

| experiment | OOF AUC | OOF obstacle recall, spread w = 0 / 1 | test obstacle / grass recall |
|---|---|---|---|
| own + patch (grassd's default inputs) | 0.916 | 0.712 / 0.728 | 0.770 / 0.949 |
| + coarse excess green 1/16 x 6x6 | 0.919 | 0.715 / 0.724 | 0.775 / 0.950 |
| + coarse gradient magnitude 1/16 x 6x6 | 0.917 | 0.714 / 0.726 | 0.758 / 0.957 |
| + coarse tile intensity std 1/16 x 6x6 | 0.917 | 0.713 / 0.728 | 0.765 / 0.951 |
| soft labels (cross-entropy on the grass fraction) | 0.915 | 0.712 / 0.728 | 0.774 / 0.945 |
| mixed blocks (0.2 < fraction < 0.8) left out of training | 0.915 | 0.707 / 0.717 | 0.759 / 0.949 |
| rows weighted by purity abs(2f - 1) + 0.1 | 0.915 | 0.708 / 0.722 | 0.765 / 0.954 |
| trees + logistic regression, linear weight 0.2 / 0.5 / 1 | 0.914 / 0.906 / 0.850 | 0.708 / 0.722, 0.686 / 0.697, 0.540 / 0.550 | 0.762 / 0.955, 0.730 / 0.962, 0.525 / 0.975 |
| frame grass prototype, weights sigmoid(0.5 s) | 0.916 | 0.712 / 0.712 | 0.766 / 0.946 |
| frame grass prototype, sigmoid(s) | 0.915 | 0.732 / 0.733 | 0.789 / 0.945 |
| frame grass prototype, sigmoid(2 s) | 0.905 | 0.711 / 0.712 | 0.737 / 0.939 |
| frame grass prototype, sigmoid(4 s) | 0.915 | 0.723 / 0.728 | 0.785 / 0.921 |
| patch from the JPEG (flip's baseline) | 0.917 | 0.711 / 0.728 | 0.769 / 0.952 |
| the same, scored as the mean of the frame and its mirror | 0.916 | 0.712 / 0.727 | 0.769 / 0.951 |
| training rows doubled with the mirrored frame's patch | 0.915 | 0.710 / 0.724 | 0.768 / 0.955 |
| the same, scored as the mean of the frame and its mirror | 0.915 | 0.711 / 0.727 | 0.770 / 0.953 |
| learning curve over all 150 frames, ~60 / ~90 / ~120 training frames per fold | - | - / 0.711, 0.741, 0.746 | - |
| frame bootstrap of own + patch (w = 1): pooled OOF, 124 frames | - | - / 0.730 +- 0.024 (90 %: 0.687..0.764) | - |
| frame bootstrap, the 26 test frames | - | - / 0.777 +- 0.038 (90 %: 0.721..0.838) | - |

Nothing here is adopted. The frame prototype at sigmoid(s) is the only row above the base
with the spread (+0.005), and its neighbours at sigmoid(0.5 s) and sigmoid(2 s) fall 0.016
below the base: that is noise in how 95 % of grass is cut, not a feature. What the table
does say:
- the figures are only as good as the frames. One standard error is 0.024 on the 124 pooled
  frames and 0.038 on the 26 test frames, so the test split cannot tell 0.775 from the 0.80
  target, and the pooled OOF figure (0.73) is the better estimate;
- more frames of the same kind would not close the gap. Going from ~90 to ~120 training
  frames gains +0.006, and the curve is flattening (0.711 at ~60 frames).
"""
import argparse
import struct

import numpy as np

OWN = 39  # vision::features::FIRST_CONTEXT_FEATURE
FIRST_PATCH = 49  # vision::features::FIRST_PATCH_FEATURE
PATCH_LEN = 108  # vision::coarse::PATCH_LEN
BLOCK = 31
FOLDS = 5


def fnv1a(data):
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def cv_fold(frame_id):
    """accuracy_study.rs `cv_fold`: group = id / 20, fold = (FNV-1a(group) >> 11) % 5."""
    n = int(frame_id[3:])
    return (fnv1a(struct.pack("<Q", n // 20)) >> 11) % FOLDS


class Dump:
    def __init__(self, path):
        lines = open(path + ".ids").read().splitlines()
        ncols = int(lines[0].split()[1])  # "columns N": frame, cell, grass fraction, DIM row
        self.ids = [line.split() for line in lines[1:]]
        a = np.fromfile(path, dtype="<f4").reshape(-1, ncols)
        self.frame = a[:, 0].astype(int)
        self.cell = a[:, 1].astype(int)
        self.grass_fraction = a[:, 2]
        self.rows = a[:, 3:]
        self.fold = np.array([cv_fold(self.ids[f][0]) for f in self.frame])
        self.test = np.array([self.ids[f][3] == "Test" for f in self.frame])
        self.labelled = ~np.isnan(self.grass_fraction)
        self.grass = self.grass_fraction >= 0.5
        self.pool = self.labelled & ~self.test


def cv(d, x, name, params=None, rounds=120, extra=None):
    import lightgbm as lgb
    from sklearn.metrics import roc_auc_score

    p = dict(objective="binary", learning_rate=0.1, num_leaves=16, max_depth=4,
             min_sum_hessian_in_leaf=5, verbose=-1, num_threads=2)
    p.update(params or {})
    oof = np.zeros(len(x))
    for j in range(FOLDS):
        tr = d.pool & (d.fold != j)
        te = d.pool & (d.fold == j)
        xj = extra(x, j) if extra else x
        model = lgb.train(p, lgb.Dataset(xj[tr], d.grass[tr]), rounds)
        oof[te] = model.predict(xj[te])
    s, y = oof[d.pool], d.grass[d.pool]
    thr = np.quantile(s[y], 0.05)
    print(f"| {name} | {roc_auc_score(y, s):.3f} | {(s[~y] < thr).mean():.3f} |", flush=True)


def frame_means(d, columns):
    out = np.zeros((len(d.rows), len(columns)))
    n = np.bincount(d.frame)
    for k, c in enumerate(columns):
        out[:, k] = (np.bincount(d.frame, weights=d.rows[:, c]) / n)[d.frame]
    return out


def pixel_codes(d, data):
    """Per sampled pixel (every 2nd in x and y inside the block grid): cell, frame, label, codes."""
    import cv2

    parts = {k: [] for k in ("cell", "frame", "label", "colour", "lbp1", "lbp2")}

    def lbp(img, ys, xs, r):
        centre = img[ys, xs]
        code = np.zeros(centre.shape, np.int64)
        h, w = img.shape
        for k, (dy, dx) in enumerate([(-r, -r), (-r, 0), (-r, r), (0, r), (r, r), (r, 0), (r, -r), (0, -r)]):
            nb = img[np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)]
            code |= (nb >= centre + 2).astype(np.int64) << k
        return code

    for f, (frame_id, cols, rows, _) in enumerate(d.ids):
        cols, rows = int(cols), int(rows)
        rgb = cv2.imread(f"{data}/train/{frame_id}/rgb.jpg")[:, :, ::-1].astype(np.int64)
        mask = cv2.imread(f"{data}/train/{frame_id}/grass_mask.png", 0)
        ys, xs = np.mgrid[0:rows * BLOCK:2, 0:cols * BLOCK:2]
        ys, xs = ys.ravel(), xs.ravel()
        p = rgb[ys, xs]
        s = rgb.sum(2)
        m = mask[ys, xs]
        parts["cell"].append((ys // BLOCK) * cols + xs // BLOCK)
        parts["frame"].append(np.full(len(ys), f))
        parts["label"].append(np.where(m >= 192, 1, np.where(m >= 64, 2, 0)))
        parts["colour"].append((p[:, 0] >> 3) << 10 | (p[:, 1] >> 3) << 5 | (p[:, 2] >> 3))
        parts["lbp1"].append(lbp(s, ys, xs, 1))
        parts["lbp2"].append(lbp(s, ys, xs, 2))
    return {k: np.concatenate(v) for k, v in parts.items()}


def table_extra(d, px, codes):
    """fn(x, j) appending nested-CV table features for the codes [(array, size)]."""
    cells = max(int(c) * int(r) for _, c, r, _ in d.ids)
    nframes = len(d.ids)
    fold_of_frame = np.full(nframes, -1)
    test_frame = np.zeros(nframes, bool)
    fold_of_frame[d.frame] = d.fold
    test_frame[d.frame] = d.test
    pfold, ptest = fold_of_frame[px["frame"]], test_frame[px["frame"]]
    gcell = px["frame"] * cells + px["cell"]
    row_of = d.frame * cells + d.cell
    cache = {}

    def features(excluded):
        if excluded not in cache:
            sel = ~ptest
            for e in excluded:
                sel &= pfold != e
            out = []
            for code, size in codes:
                g = np.bincount(code[sel & (px["label"] == 1)], minlength=size).astype(float)
                o = np.bincount(code[sel & (px["label"] == 0)], minlength=size).astype(float)
                prior = g.sum() / (g.sum() + o.sum())
                lo = np.log((g + 20 * prior) / (o + 20 * (1 - prior))) - np.log(prior / (1 - prior))
                v = lo[code]
                n = np.maximum(np.bincount(gcell, minlength=nframes * cells), 1)
                mean = np.bincount(gcell, weights=v, minlength=nframes * cells) / n
                sq = np.bincount(gcell, weights=v * v, minlength=nframes * cells) / n
                pos = np.bincount(gcell, weights=v > 0, minlength=nframes * cells) / n
                out.append(np.stack([mean, np.sqrt(np.maximum(sq - mean * mean, 0)), pos], 1))
            cache[excluded] = np.concatenate(out, 1)[row_of]
        return cache[excluded]

    def extra(x, j):
        t = features((j,)).copy()
        for k in range(FOLDS):
            if k != j:
                inner = d.fold == k
                t[inner] = features(tuple(sorted((j, k))))[inner]
        return np.concatenate([x, t], 1)

    return extra


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dump", required=True)
    ap.add_argument("--data", default="../shared/datasets/ycor-dev")
    ap.add_argument("--only", default="baseline,capacity,frame,tables,spread,patch,"
                    "channels,labels,blend,prototype,flip,curve,bootstrap,diversity")
    a = ap.parse_args()
    d = Dump(a.dump)
    own = d.rows[:, :OWN]
    names = ["chroma_r", "chroma_g", "exg", "intensity", "exg_std", "intensity_std", "saturation"]
    print("| experiment | OOF AUC | OOF obstacle recall @ grass 0.95 |\n|---|---|---|")
    only = a.only.split(",")
    big = dict(max_depth=8, num_leaves=63, learning_rate=0.05, min_sum_hessian_in_leaf=20,
               feature_fraction=0.7, bagging_fraction=0.8, bagging_freq=1)
    if "baseline" in only:
        cv(d, own, "own, LightGBM depth 4 x 120")
    if "capacity" in only:
        cv(d, own, "own, depth 6 x 150, min hessian 40",
           dict(max_depth=6, num_leaves=64, min_sum_hessian_in_leaf=40), 150)
        cv(d, own, "own, 63 leaves x 400 at 0.05, bagged", big, 400)
        # Every column but the coarse patch (the dump holds it since the fourth round).
        cols = np.r_[0:FIRST_PATCH, FIRST_PATCH + PATCH_LEN:d.rows.shape[1]]
        cv(d, d.rows[:, cols], "every dumped column, 63 leaves x 400 at 0.05, bagged", big, 400)
    if "frame" in only:
        # Columns 1..7 of the feature vector are the block's colour means (FEATURE_NAMES).
        fm = frame_means(d, list(range(1, 1 + len(names))))
        cv(d, np.concatenate([own, fm], 1), "own + frame means of 7 colour features")
    if "tables" in only:
        px = pixel_codes(d, a.data)
        col, l1, l2 = px["colour"], px["lbp1"], px["lbp2"]
        coarse = ((col >> 11) & 15) << 8 | ((col >> 6) & 15) << 4 | ((col >> 1) & 15)
        for name, codes in [
            ("colour table", [(col, 32768)]),
            ("LBP r1 table", [(l1, 256)]),
            ("LBP r2 table", [(l2, 256)]),
            ("colour + LBP r1 + r2 tables", [(col, 32768), (l1, 256), (l2, 256)]),
            ("colour + LBP r1 + r2 + joint colour4 x LBP r2 tables",
             [(col, 32768), (l1, 256), (l2, 256), (coarse * 256 + l2, 4096 * 256)]),
        ]:
            cv(d, own, "own + " + name, extra=table_extra(d, px, codes))
    if "spread" in only:
        spread(d, own)
    if "patch" in only:
        patch(d, own, a.data)
    if any(e in only for e in ("channels", "labels", "blend", "prototype", "flip", "curve", "bootstrap")):
        fifth_round(d, own, a.data, only)
    if "diversity" in only:
        tree_diversity(d, own)


def tree_diversity(d, own):
    """Sixth round's control (`examples/cnn_screen.py` averages the trees with a network): do
    other tree models, averaged with the base, give the same gain? Trees on the patch alone,
    trees on a context label (the block's grass fraction mixed 1:8 with its neighbours' mean),
    and deep bagged trees."""
    patch = d.rows[:, FIRST_PATCH:FIRST_PATCH + PATCH_LEN]
    base = np.concatenate([own, patch], 1)
    trees = fit_scores(d, base, test=True)
    report(d, "own + patch (the base)", trees)
    f = np.nan_to_num(d.grass_fraction)
    with np.errstate(all="ignore"):
        nb = neighbour_mean(d, np.where(d.labelled, f, np.nan))
    context = np.where(np.isnan(nb), f, (f + 8 * np.nan_to_num(nb)) / 9)
    deep = dict(DEEP, max_depth=8, num_leaves=255, learning_rate=0.05, feature_fraction=0.5,
                bagging_fraction=0.7, bagging_freq=1, seed=7)
    for name, other in [
        ("trees on the patch alone", fit_scores(d, patch, test=True)),
        ("trees on the 3x3 context label", fit_scores(d, base, dict(DEEP, objective="cross_entropy"),
                                                      label=context, test=True)),
        ("deep bagged trees (depth 8, 300 x 0.05, half the features)", fit_scores(d, base, deep, rounds=300, test=True)),
    ]:
        report(d, name, other)
        report(d, f"the base averaged with {name}, a = 0.5", (trees + other) / 2)


DEEP = dict(objective="binary", learning_rate=0.1, num_leaves=64, max_depth=6,
            min_sum_hessian_in_leaf=40, verbose=-1, num_threads=2)


def grid_shape(d):
    return max(int(r) for _, _, r, _ in d.ids), max(int(c) for _, c, _, _ in d.ids)


def neighbour_mean(d, s):
    """Per row: the mean of its cell's existing 8 neighbours' scores (NaN where none)."""
    rows, cols = grid_shape(d)
    grid = np.full((len(d.ids), rows + 2, cols + 2), np.nan)
    grid[d.frame, 1 + d.cell // cols, 1 + d.cell % cols] = s
    nb = np.stack([grid[:, 1 + dy:1 + dy + rows, 1 + dx:1 + dx + cols]
                   for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])
    with np.errstate(all="ignore"):
        return np.nanmean(nb, 0)[d.frame, d.cell // cols, d.cell % cols]


def spread_scores(d, s, w):
    """The one-sided spread (vision::postfilter::NeighbourSpread): s + w * min(mean, 0)."""
    return s + w * np.minimum(np.nan_to_num(neighbour_mean(d, s)), 0)


def fit_scores(d, x, params=DEEP, rounds=150, label=None, weight=None, train=None, test=False):
    """Raw scores: out of fold for every non-test row (training on the pool's other folds,
    restricted to `train` if given); with `test`, test rows from a model on the whole pool."""
    import lightgbm as lgb

    label = d.grass if label is None else label
    out = np.zeros(len(x))
    for j in list(range(FOLDS)) + ([-1] if test else []):
        tr = d.pool & (d.fold != j) if j >= 0 else d.pool.copy()
        te = ~d.test & (d.fold == j) if j >= 0 else d.test
        if train is not None:
            tr &= train
        ds = lgb.Dataset(x[tr], label[tr], weight=None if weight is None else weight[tr])
        out[te] = lgb.train(params, ds, rounds).predict(x[te], raw_score=True)
    return out


def recall_at_95(d, s, rows=None):
    """Obstacle recall and grass recall over `rows` (default: the pool) at the threshold that
    keeps 95 % of the pool's grass."""
    sp, y = s[d.pool], d.grass[d.pool]
    thr = np.quantile(sp[y], 0.05)
    rows = d.pool if rows is None else rows
    st, yt = s[rows], d.grass[rows]
    return (st[~yt] < thr).mean(), (st[yt] >= thr).mean()


def report(d, name, s):
    """One fifth-round table row: OOF AUC, OOF obstacle recall without / with the spread, and
    the test frames' obstacle / grass recall with the spread at the OOF threshold."""
    from sklearn.metrics import roc_auc_score

    auc = roc_auc_score(d.grass[d.pool], s[d.pool])
    spread = spread_scores(d, s, 1.0)
    test_obstacle, test_grass = recall_at_95(d, spread, d.test & d.labelled)
    print(f"| {name} | {auc:.3f} | {recall_at_95(d, s)[0]:.3f} / {recall_at_95(d, spread)[0]:.3f} "
          f"| {test_obstacle:.3f} / {test_grass:.3f} |", flush=True)


def spread(d, own):
    """One-sided neighbour spread of out-of-fold raw scores: s' = s + w * min(mean of the
    existing 8-neighbours' s, 0). A block's score is only ever lowered by obstacle-looking
    neighbours, never raised by grass-looking ones."""
    oof = fit_scores(d, own)
    for w in (0.0, 0.5, 1.0):
        obstacle = recall_at_95(d, spread_scores(d, oof, w))[0]
        print(f"| own, depth 6 x 150, one-sided neighbour spread w = {w} | - | {obstacle:.3f} |")


def coarse_planes(img, kind, scale):
    """The frame shrunk `scale` times (area mean) as an (h, w, channels) array: "rgb", or
    per pixel excess green (2g - r - b of the chromaticities), Prewitt gradient magnitude of
    the intensity, or "tilestd" (each tile's intensity standard deviation)."""
    import cv2

    f = img.astype(np.float32)
    size = (f.shape[1] // scale, f.shape[0] // scale)
    shrink = lambda a: cv2.resize(a, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1)
    intensity = f.mean(2)
    if kind == "rgb":
        return shrink(f)
    if kind == "exg":
        chroma = f / (f.sum(2, keepdims=True) + 1)
        return shrink(2 * chroma[..., 1] - chroma[..., 0] - chroma[..., 2])
    if kind == "edge":
        k = np.array([[-1, 0, 1]] * 3, np.float32)
        gx, gy = cv2.filter2D(intensity, -1, k), cv2.filter2D(intensity, -1, k.T)
        return shrink(np.sqrt(gx * gx + gy * gy))
    if kind == "tilestd":
        m, m2 = shrink(intensity), shrink(intensity * intensity)
        return np.sqrt(np.maximum(m2 - m * m, 0))
    raise ValueError(kind)


def coarse_patches(d, data, scale, side, kind="rgb", flip=False):
    """Per cell: a side x side patch of the frame shrunk `scale` times (area mean), each channel
    normalised by the shrunk frame's mean and (std + 1), around the block centre with the
    border replicated (what vision::coarse computes, there from every 4th pixel). With
    `flip`, the patch is taken from the mirrored frame around the mirrored block centre."""
    import cv2

    out = None
    for f, (frame_id, cols, _, _) in enumerate(d.ids):
        img = cv2.imread(f"{data}/train/{frame_id}/rgb.jpg")[:, :, ::-1]
        width = img.shape[1]
        small = coarse_planes(img[:, ::-1] if flip else img, kind, scale)
        flat = small.reshape(-1, small.shape[2])
        small = (small - flat.mean(0)) / (flat.std(0) + (1 if kind in ("rgb", "edge", "tilestd") else 0.01))
        if out is None:
            out = np.zeros((len(d.rows), side * side * small.shape[2]), np.float32)
        pad = np.pad(small, ((side, side), (side, side), (0, 0)), mode="edge")
        for k in np.where(d.frame == f)[0]:
            r, c = divmod(int(d.cell[k]), int(cols))
            x = c * BLOCK + BLOCK // 2
            x = width - 1 - x if flip else x
            cy = (r * BLOCK + BLOCK // 2) // scale + side - side // 2
            cx = x // scale + side - side // 2
            out[k] = pad[cy:cy + side, cx:cx + side].ravel()
    return out


def patch(d, own, data):
    """Own features + a coarse colour patch around the block, then the one-sided spread."""
    from sklearn.metrics import roc_auc_score

    for scale, side in [(8, 12), (16, 6), (8, 8), (16, 8), (16, 12), (32, 6), (32, 4)]:
        oof = fit_scores(d, np.concatenate([own, coarse_patches(d, data, scale, side)], 1))
        res = [f"{recall_at_95(d, spread_scores(d, oof, w))[0]:.3f}" for w in (0.0, 1.0)]
        auc = roc_auc_score(d.grass[d.pool], oof[d.pool])
        print(f"| own + patch 1/{scale} x {side}x{side}, spread w = 0 / 1 | {auc:.3f} | {' / '.join(res)} |",
              flush=True)


def fifth_round(d, own, data, only):
    """Own features + grassd's patch (from the dump), and what might add to it."""
    base = np.concatenate([own, d.rows[:, FIRST_PATCH:FIRST_PATCH + PATCH_LEN]], 1)
    print("\n| experiment | OOF AUC | OOF obstacle recall, spread w = 0 / 1 "
          "| test obstacle / grass recall (w = 1, OOF threshold) |\n|---|---|---|---|")
    if "channels" in only or "labels" in only or "blend" in only:
        report(d, "own + patch (grassd's default inputs)", fit_scores(d, base, test=True))
    if "channels" in only:
        for kind in ("exg", "edge", "tilestd"):
            x = np.concatenate([base, coarse_patches(d, data, 16, 6, kind)], 1)
            report(d, f"own + patch + coarse {kind} 1/16 x 6x6", fit_scores(d, x, test=True))
    if "labels" in only:
        f = np.nan_to_num(d.grass_fraction)
        report(d, "soft labels (cross-entropy on the grass fraction)",
               fit_scores(d, base, dict(DEEP, objective="cross_entropy"), label=f, test=True))
        report(d, "mixed blocks (0.2 < fraction < 0.8) left out of training",
               fit_scores(d, base, train=(f <= 0.2) | (f >= 0.8), test=True))
        report(d, "rows weighted by purity abs(2f - 1) + 0.1",
               fit_scores(d, base, weight=np.abs(2 * f - 1) + 0.1, test=True))
    if "blend" in only:
        blend(d, base)
    if "prototype" in only:
        for temperature in (0.5, 1.0, 2.0, 4.0):
            report(d, f"two stages, frame grass prototype, weights sigmoid({temperature} s)",
                   prototype(d, own, base, temperature))
    if "flip" in only:
        for augment in (False, True):
            plain, mirrored = flip_scores(d, own, data, augment)
            trained = "training rows doubled with the mirrored frame's patch" if augment else "not augmented"
            report(d, f"own + patch 1/16 x 6x6 from the JPEG, {trained}", plain)
            report(d, f"the same, scored as the mean of the frame and its mirror", (plain + mirrored) / 2)
    if "curve" in only:
        learning_curve(d, base)
    if "bootstrap" in only:
        bootstrap(d, spread_scores(d, fit_scores(d, base, test=True), 1.0))


def blend(d, base):
    """Trees blended with a logistic regression: (1 - a) * tree logit + a * linear logit."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    trees = fit_scores(d, base, test=True)
    linear = np.zeros(len(base))
    for j in list(range(FOLDS)) + [-1]:
        tr = d.pool & (d.fold != j) if j >= 0 else d.pool
        te = ~d.test & (d.fold == j) if j >= 0 else d.test
        scale = StandardScaler().fit(base[tr])
        model = LogisticRegression(C=0.1, max_iter=300).fit(scale.transform(base[tr]), d.grass[tr])
        linear[te] = model.decision_function(scale.transform(base[te]))
    for a in (0.2, 0.5, 1.0):
        report(d, f"trees + logistic regression, linear weight {a}", (1 - a) * trees + a * linear)


def prototype(d, own, base, temperature):
    """A second tree stage that also sees each block's own features minus its frame's grass
    prototype: the mean of the frame's blocks weighted by sigmoid(t * first-stage score), over
    the global std, plus the frame's summed weight per block. First-stage scores come from
    nested folds, so no row's prototype saw its own label (nor, for the outer fold j, fold j)."""
    import lightgbm as lgb

    nf = len(d.ids)
    scale = own.std(0) + 1e-6
    cache = {}

    def first_stage(excluded):
        if excluded not in cache:
            tr = d.pool.copy()
            for e in excluded:
                if e >= 0:
                    tr &= d.fold != e
            model = lgb.train(DEEP, lgb.Dataset(base[tr], d.grass[tr]), 150)
            cache[excluded] = model.predict(base, raw_score=True)
        return cache[excluded]

    def features(s):
        w = 1 / (1 + np.exp(-temperature * s))
        total = np.bincount(d.frame, weights=w, minlength=nf) + 1e-6
        out = [(own[:, c] - (np.bincount(d.frame, weights=w * own[:, c], minlength=nf) / total)[d.frame])
               / scale[c] for c in range(1, OWN)]
        out.append((total / np.bincount(d.frame, minlength=nf))[d.frame])
        return np.stack(out, 1)

    scores = np.zeros(len(base))
    for j in list(range(FOLDS)) + [-1]:
        proto = np.zeros((len(base), OWN))
        for k in range(FOLDS):
            rows = d.fold == k
            proto[rows] = features(first_stage(tuple(sorted({j, k}))))[rows]
        proto[d.test] = features(first_stage((j,)))[d.test]
        x = np.concatenate([base, proto], 1)
        tr = d.pool & (d.fold != j) if j >= 0 else d.pool
        te = ~d.test & (d.fold == j) if j >= 0 else d.test
        scores[te] = lgb.train(DEEP, lgb.Dataset(x[tr], d.grass[tr]), 150).predict(x[te], raw_score=True)
    return scores


def flip_scores(d, own, data, augment):
    """Scores of the plain rows and of the same rows with the mirrored frame's patch (the
    mirrored frame gives the same block statistics: the Prewitt magnitudes are mirror-
    symmetric). With `augment`, training rows are doubled with their mirrored twins."""
    import lightgbm as lgb

    plain = np.concatenate([own, coarse_patches(d, data, 16, 6)], 1)
    mirrored = np.concatenate([own, coarse_patches(d, data, 16, 6, flip=True)], 1)
    scores, mirror_scores = np.zeros(len(plain)), np.zeros(len(plain))
    for j in list(range(FOLDS)) + [-1]:
        tr = d.pool & (d.fold != j) if j >= 0 else d.pool
        te = ~d.test & (d.fold == j) if j >= 0 else d.test
        x, y = plain[tr], d.grass[tr]
        if augment:
            x, y = np.concatenate([x, mirrored[tr]]), np.concatenate([y, y])
        model = lgb.train(DEEP, lgb.Dataset(x, y), 150)
        scores[te] = model.predict(plain[te], raw_score=True)
        mirror_scores[te] = model.predict(mirrored[te], raw_score=True)
    return scores, mirror_scores


def bootstrap(d, s, reps=300):
    """How far the figures can be trusted: frames resampled with replacement (blocks of one
    frame are not independent), obstacle recall at each resample's own 95 % grass threshold."""
    rng = np.random.default_rng(0)
    for name, rows in (("pooled OOF, train + validation", d.pool), ("test", d.test & d.labelled)):
        frames = np.unique(d.frame[rows])
        of_frame = {f: np.where(rows & (d.frame == f))[0] for f in frames}
        figures = []
        for _ in range(reps):
            pick = np.concatenate([of_frame[f] for f in rng.choice(frames, len(frames))])
            sp, y = s[pick], d.grass[pick]
            figures.append((sp[~y] < np.quantile(sp[y], 0.05)).mean())
        lo, hi = np.percentile(figures, [5, 95])
        print(f"| frame bootstrap, {name} ({len(frames)} frames), own + patch, w = 1 | - | - / "
              f"{np.mean(figures):.3f} +- {np.std(figures):.3f} (90 %: {lo:.3f}..{hi:.3f}) | - |", flush=True)


def learning_curve(d, base):
    """How much more frames would help: grouped 5-fold CV over all 150 frames (test frames
    included: nothing here is chosen), each fold's training frames thinned at random."""
    import lightgbm as lgb

    rng = np.random.default_rng(1)
    every = d.labelled
    for share in (0.5, 0.75, 1.0):
        figures = []
        for _ in range(2 if share < 1 else 1):
            keep = rng.random(len(d.ids)) < share
            scores = np.zeros(len(base))
            for j in range(FOLDS):
                tr = every & (d.fold != j) & keep[d.frame]
                te = d.fold == j
                scores[te] = lgb.train(DEEP, lgb.Dataset(base[tr], d.grass[tr]), 150).predict(
                    base[te], raw_score=True)
            s = spread_scores(d, scores, 1.0)[every]
            y = d.grass[every]
            figures.append(f"{(s[~y] < np.quantile(s[y], 0.05)).mean():.3f}")
        print(f"| learning curve: {share:.0%} of each fold's training frames (~{share * 120:.0f}) "
              f"| - | - / {', '.join(figures)} (OOF over all 150 frames) | - |", flush=True)


if __name__ == "__main__":
    main()
