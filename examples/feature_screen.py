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
        [--only baseline,capacity,frame,tables,spread,patch]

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
    ap.add_argument("--only", default="baseline,capacity,frame,tables,spread,patch")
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


def spread(d, own):
    """One-sided neighbour spread of out-of-fold raw scores: s' = s + w * min(mean of the
    existing 8-neighbours' s, 0). A block's score is only ever lowered by obstacle-looking
    neighbours, never raised by grass-looking ones."""
    import lightgbm as lgb

    p = dict(objective="binary", learning_rate=0.1, num_leaves=64, max_depth=6,
             min_sum_hessian_in_leaf=40, verbose=-1, num_threads=2)
    oof = np.zeros(len(own))
    for j in range(FOLDS):
        tr = d.pool & (d.fold != j)
        te = ~d.test & (d.fold == j)
        oof[te] = lgb.train(p, lgb.Dataset(own[tr], d.grass[tr]), 150).predict(own[te], raw_score=True)
    cols = max(int(c) for _, c, _, _ in d.ids)
    rows = max(int(r) for _, _, r, _ in d.ids)
    grid = np.full((len(d.ids), rows + 2, cols + 2), np.nan)
    grid[d.frame, 1 + d.cell // cols, 1 + d.cell % cols] = oof
    nb = np.stack([grid[:, 1 + dy:1 + dy + rows, 1 + dx:1 + dx + cols]
                   for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])
    mean = np.nanmean(nb, 0)[d.frame, d.cell // cols, d.cell % cols]
    for w in (0.0, 0.5, 1.0):
        s = oof + w * np.minimum(np.nan_to_num(mean), 0)
        sp, y = s[d.pool], d.grass[d.pool]
        thr = np.quantile(sp[y], 0.05)
        print(f"| own, depth 6 x 150, one-sided neighbour spread w = {w} | - | {(sp[~y] < thr).mean():.3f} |")


def coarse_patches(d, data, scale, side):
    """Per cell: a side x side patch of the frame shrunk `scale` times (area mean), each channel
    normalised by the shrunk frame's mean and (std + 1), around the block centre with the
    border replicated (what vision::coarse computes, there from every 4th pixel)."""
    import cv2

    out = np.zeros((len(d.rows), side * side * 3), np.float32)
    for f, (frame_id, cols, _, _) in enumerate(d.ids):
        img = cv2.imread(f"{data}/train/{frame_id}/rgb.jpg")[:, :, ::-1].astype(np.float32)
        small = cv2.resize(img, (img.shape[1] // scale, img.shape[0] // scale),
                           interpolation=cv2.INTER_AREA)
        flat = small.reshape(-1, 3)
        small = (small - flat.mean(0)) / (flat.std(0) + 1)
        pad = np.pad(small, ((side, side), (side, side), (0, 0)), mode="edge")
        for k in np.where(d.frame == f)[0]:
            r, c = divmod(int(d.cell[k]), int(cols))
            cy = (r * BLOCK + BLOCK // 2) // scale + side - side // 2
            cx = (c * BLOCK + BLOCK // 2) // scale + side - side // 2
            out[k] = pad[cy:cy + side, cx:cx + side].ravel()
    return out


def patch(d, own, data):
    """Own features + a coarse colour patch around the block, then the one-sided spread."""
    import lightgbm as lgb

    p = dict(objective="binary", learning_rate=0.1, num_leaves=64, max_depth=6,
             min_sum_hessian_in_leaf=40, verbose=-1, num_threads=2)
    cols = max(int(c) for _, c, _, _ in d.ids)
    rows = max(int(r) for _, _, r, _ in d.ids)
    for scale, side in [(8, 12), (16, 6), (8, 8), (16, 8), (16, 12), (32, 6), (32, 4)]:
        x = np.concatenate([own, coarse_patches(d, data, scale, side)], 1)
        oof = np.zeros(len(x))
        for j in range(FOLDS):
            tr = d.pool & (d.fold != j)
            te = ~d.test & (d.fold == j)
            oof[te] = lgb.train(p, lgb.Dataset(x[tr], d.grass[tr]), 150).predict(x[te], raw_score=True)
        grid = np.full((len(d.ids), rows + 2, cols + 2), np.nan)
        grid[d.frame, 1 + d.cell // cols, 1 + d.cell % cols] = oof
        nb = np.stack([grid[:, 1 + dy:1 + dy + rows, 1 + dx:1 + dx + cols]
                       for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])
        with np.errstate(all="ignore"):
            mean = np.nanmean(nb, 0)[d.frame, d.cell // cols, d.cell % cols]
        res = []
        for w in (0.0, 1.0):
            s = oof + w * np.minimum(np.nan_to_num(mean), 0)
            sp, y = s[d.pool], d.grass[d.pool]
            res.append(f"{(sp[~y] < np.quantile(sp[y], 0.05)).mean():.3f}")
        from sklearn.metrics import roc_auc_score

        auc = roc_auc_score(d.grass[d.pool], oof[d.pool])
        print(f"| own + patch 1/{scale} x {side}x{side}, spread w = 0 / 1 | {auc:.3f} | {' / '.join(res)} |",
              flush=True)


if __name__ == "__main__":
    main()
