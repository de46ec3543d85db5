#!/usr/bin/env python3
"""Is there accuracy left for a learned wide-receptive-field model? (issue 7, research only)

A small fully convolutional network, trained from scratch on the train + validation frames of
ycor-dev with dense (pixel) supervision, scored on the same 31x31 blocks and the same grouped
5-fold CV as the accuracy study and `examples/feature_screen.py` (pooled out-of-fold obstacle
recall at 95 % grass recall, the one-sided neighbour spread, the 26 test frames at the OOF
threshold). It answers one question before anything is built in Rust: does a model that sees
the whole frame beat the block statistics + coarse patch (0.712 / 0.728 OOF), alone, stacked
under the trees as one more feature, or averaged with them?

    STUDY_DUMP=/tmp/feat4b.bin cargo run --release --all-features --example accuracy_study -- \
        --data ../shared/datasets/ycor-dev --subsample 4
    pip install torch lightgbm scikit-learn opencv-python-headless   # not needed by grassd or CI
    python3 examples/cnn_screen.py --dump /tmp/feat4b.bin --data ../shared/datasets/ycor-dev \
        --epochs 100 --separable --width 16 [--seed 1] [--no-bn]   # the lead below
    # the others: --epochs 60 [--scale-in 8 --no-stack] [--stack]; --tiny --scale-in 16|8|4 --width 8 --lr 1e-2

Inputs: the frame at 1/scale-in (1/4: 256x136 for ycor's 1024x544): RGB normalised per frame
and channel (mean, std + 1, as `vision::coarse` does), RGB / 255 and the pixel row
(perspective). Networks (all end at 1/16 with a 1x1 convolution giving a grass logit per 16x16
pixels):
- big: 3x3 convolutions with batch norm, 16-32-32-48 channels, two of stride 2, then three
  3x3 of 48 channels dilated 2, 4, 8 (a receptive field of most of the frame);
- tiny: 8 channels throughout, no batch norm, stride-2 3x3s down to 1/16, then 3x3s dilated
  1, 2, 4, 8;
- separable (MobileNet-like): a 3x3 stride-2 stem of 16 channels, then depthwise 3x3 +
  pointwise 1x1 stages of 32 channels with batch norm: one of stride 2, three dilated 2, 4, 8.
The loss is the cross-entropy against each 16x16 cell's grass fraction among labelled pixels,
weighted by the labelled share; AdamW, one-cycle learning rate, batches of 8. A block's score
is the mean of the bilinearly upsampled logit over its pixels. Augmentation: horizontal
mirroring and a random per-frame gain. Test-frame scores are the mean of the five fold models.
Stacking feeds the network's out-of-fold block score to the trees as one more column (the
classic stacking leak applies and flatters it a little); averaging takes (1 - a) x the trees'
raw score + a x the network's logit, then the spread. MACs are per 640x480 frame (counted by
hooks on the convolutions); ms is PyTorch on one thread, 640x480, batch norm not folded.

Results (2026-12-18, subsample-4 dump, 2 vCPUs; trees = grassd's default inputs, own + patch,
LightGBM depth 6 x 150, OOF 0.712 / 0.728, test 0.770 / 0.949):

| network | weights | MACs, ms | alone: OOF AUC, OOF w = 0 / 1, test | averaged, a = 0.5: OOF AUC, OOF w = 0 / 1, test |
|---|---|---|---|---|
| big, 1/4, 60 epochs | 91 457 | 177 M, 5.4 ms | 0.923, 0.716 / 0.715, 0.756 / 0.972 | 0.935, 0.756 / 0.756, 0.810 / 0.962 |
| big, 1/8, 60 epochs | 78 545 | 101 M | 0.919, 0.690 / 0.689, 0.732 / 0.980 | - |
| tiny, 1/16, 100 epochs | 2 857 | 3.4 M | 0.885, 0.633 / 0.634, 0.676 / 0.970 | 0.921, 0.723 / 0.723, 0.783 / 0.961 |
| tiny, 1/8 | 2 857 | 3.4 M, 0.7 ms | 0.890, 0.647 / 0.642, 0.706 / 0.966 | 0.922, 0.734 / 0.731, 0.798 / 0.957 |
| tiny, 1/4 | 3 441 | 5.9 M | 0.884, 0.632 / 0.634, 0.691 / 0.970 | 0.921, 0.721 / 0.723, 0.791 / 0.960 |
| separable, 1/4, 100 epochs | 5 921 | 10.4 M, 1.7 ms | 0.921, 0.711 / 0.713, 0.759 / 0.955 | 0.933, 0.750 / 0.746, 0.800 / 0.953 |
| the same, second seed | 5 921 | | 0.911, 0.679 / 0.683, 0.735 / 0.973 | 0.927, 0.748 / 0.748, 0.809 / 0.951 |
| the same without batch norm (biases instead) | 5 777 | 10.4 M | 0.894, 0.661 / 0.664, 0.740 / 0.955 | 0.923, 0.726 / 0.730, 0.794 / 0.955 |
| second seed, a block scored by the logit at its centre (`--centre`, as `examples/net_cost.rs`) | 5 921 | | 0.910, 0.673 / 0.681, 0.730 / 0.974 | 0.927, 0.745 / 0.747, 0.806 / 0.953 |
| the same with batch norm, an 8-channel stem (`--stem 8`) | 5 073 | 7.6 M | 0.910, 0.655 / 0.655, 0.710 / 0.973 | 0.929, 0.737 / 0.739, 0.800 / 0.955 |

Other rows: a = 0.25 / 0.75 with the big network 0.748 / 0.741 (w = 1), with the separable
one 0.744 / 0.736 and 0.744 / 0.728; stacking the big network's score into the trees 0.714 /
0.719 (test 0.770 / 0.975), into the own features alone 0.711 / 0.719. Paired frame bootstrap
of the averaged separable network's gain over the trees (second seed, pooled OOF, w = 1, 300
resamples): +0.020 +- 0.012, 90 %: -0.000..+0.039, a gain in 95 % of resamples; with the
8-channel stem +0.011 +- 0.013 (78 %). Control: other tree models averaged with the base
(`feature_screen.py --only diversity`) give 0.704-0.733, so the gain is the network's.

What it says:
- a network that sees the frame, trained with dense labels, is as good alone as everything
  before it (0.716 against 0.712 without the spread): a different model family hits the same
  ceiling, which supports the ceiling being the labels, not the method;
- but its errors differ from the trees': their average is the first thing in six rounds to
  move the pooled figure by about one standard error (0.728 to 0.746-0.756), and on the 26 test
  frames it reaches the issue's target (0.800-0.810 obstacle recall at 0.951-0.962 grass
  recall; the network's test scores are its five fold models averaged, which flatters them a
  little). Stacking it as a tree feature does not (the trees learn to lean on it);
- capacity at full 1/4 resolution matters: 8-channel networks add little (0.723-0.734), the
  separable network keeps most of the big one's gain at 1/17 of its MACs, but only when
  trained with batch norm (without it: 0.730, paired gain +0.001 +- 0.012);
- cost: the separable network is 10.4 M multiply-adds per 640x480 frame. Its forward pass in
  Rust (`examples/net_cost.rs`, random weights, channels-last) takes a median of 0.55-0.58 ms
  with explicit AVX2 + FMA kernels (0.14 ms of it the scalar 1/4-scale input; autovectorised
  loops 0.80-0.83 ms), next to the vision step's 0.45 ms: ~1.0 ms together, at the 1 ms
  budget. grassd would need it trained by `grassd train` (backprop through batch norm, folded
  into the weights at export) and its input taken from the pixels the block pass already
  samples. Trained in Rust since (`src/vision/net.rs`, `accuracy_study --only network`):
  averaged with the trees, test 0.779 at grass 0.963, AUC 0.951 (trees 0.775 / 0.945, AUC
  0.942), but 3-fold OOF 0.725 against the trees' 0.737; not yet used by `grassd train`.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import feature_screen as fs  # noqa: E402

SCALE_OUT = 16


def load_frames(d, data, scale_in):
    """Per frame: input planes (C, H/scale_in, W/scale_in), target fraction and weight at 1/16."""
    import cv2

    inputs, targets, weights = [], [], []
    for frame_id, _, _, _ in d.ids:
        img = cv2.imread(f"{data}/train/{frame_id}/rgb.jpg")[:, :, ::-1].astype(np.float32)
        mask = cv2.imread(f"{data}/train/{frame_id}/grass_mask.png", 0)
        h, w = img.shape[:2]
        small = cv2.resize(img, (w // scale_in, h // scale_in), interpolation=cv2.INTER_AREA)
        flat = small.reshape(-1, 3)
        norm = (small - flat.mean(0)) / (flat.std(0) + 1)
        rows = np.repeat(np.linspace(0, 1, small.shape[0], dtype=np.float32)[:, None], small.shape[1], 1)
        inputs.append(np.concatenate([norm, small / 255, rows[..., None]], 2).transpose(2, 0, 1))
        grass = (mask >= 192).astype(np.float32)
        known = ((mask >= 192) | (mask < 64)).astype(np.float32)
        size = (w // SCALE_OUT, h // SCALE_OUT)
        g = cv2.resize(grass, size, interpolation=cv2.INTER_AREA)
        k = cv2.resize(known, size, interpolation=cv2.INTER_AREA)
        targets.append(np.where(k > 0, g / np.maximum(k, 1e-6), 0))
        weights.append(k)
    return np.stack(inputs), np.stack(targets), np.stack(weights)


def network(channels, width, scale_in, tiny=False, stem=None):
    """Stride-2 stages from 1/scale_in down to 1/16, then dilated 3x3s and a 1x1 logit. `tiny`:
    `width` channels throughout, no batch norm (what grassd could afford per frame and train
    itself): 3x3 convolutions of stride 2 down to 1/16, then 3x3 dilated 1, 2, 4, 8, then 1x1."""
    import torch.nn as nn

    def block(cin, cout, stride=1, dilation=1):
        return [nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
                nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    if tiny in ("separable", "separable-no-bn"):
        # MobileNet-style: a full 3x3 stride-2 stem, then depthwise 3x3 + pointwise 1x1 stages.
        bn = tiny == "separable"
        if not bn:
            def block(cin, cout, stride=1, dilation=1):
                return [nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation), nn.ReLU()]

        def separable(cin, cout, stride=1, dilation=1):
            norm = [nn.BatchNorm2d(cout)] if bn else []
            return [nn.Conv2d(cin, cin, 3, stride, padding=dilation, dilation=dilation, groups=cin, bias=False),
                    nn.Conv2d(cin, cout, 1, bias=not bn), *norm, nn.ReLU(inplace=True)]

        assert scale_in == 4
        stem = stem or width
        layers = block(channels, stem, 2) + separable(stem, 2 * width, 2)
        for dilation in (2, 4, 8):
            layers += separable(2 * width, 2 * width, 1, dilation)
        return nn.Sequential(*layers, nn.Conv2d(2 * width, 1, 1))
    if tiny:
        layers = [nn.Conv2d(channels, width, 3, padding=1, stride=1 if scale_in == 16 else 2), nn.ReLU()]
        if scale_in == 4:
            layers += [nn.Conv2d(width, width, 3, padding=1, stride=2), nn.ReLU()]
        for dilation in (1, 2, 4, 8):
            layers += [nn.Conv2d(width, width, 3, padding=dilation, dilation=dilation), nn.ReLU()]
        return nn.Sequential(*layers, nn.Conv2d(width, 1, 1))

    def block(cin, cout, stride=1, dilation=1):
        return [nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
                nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    w = width
    layers = {4: block(channels, w) + block(w, 2 * w, 2) + block(2 * w, 2 * w) + block(2 * w, 3 * w, 2),
              8: block(channels, 2 * w) + block(2 * w, 3 * w, 2),
              16: block(channels, 3 * w)}[scale_in]
    return nn.Sequential(*layers, *block(3 * w, 3 * w, 1, 2), *block(3 * w, 3 * w, 1, 4),
                         *block(3 * w, 3 * w, 1, 8), nn.Conv2d(3 * w, 1, 1))


def train(x, t, wt, epochs, width, scale_in, seed, tiny=False, lr=3e-3, stem=None):
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = network(x.shape[1], width, scale_in, tiny, stem)
    opt = torch.optim.AdamW(net.parameters(), lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * ((len(x) + 7) // 8))
    xt, tt, wtt = map(torch.from_numpy, (x, t, wt))
    net.train()
    for _ in range(epochs):
        order = rng.permutation(len(x))
        for b in range(0, len(x), 8):
            idx = order[b:b + 8]
            xb, tb, wb = xt[idx].clone(), tt[idx].clone(), wtt[idx].clone()
            flip = torch.from_numpy(rng.random(len(idx)) < 0.5)
            xb[flip], tb[flip], wb[flip] = xb[flip].flip(-1), tb[flip].flip(-1), wb[flip].flip(-1)
            gain = torch.from_numpy(rng.uniform(0.8, 1.2, len(idx)).astype(np.float32))
            xb[:, 3:6] *= gain[:, None, None, None]  # the raw channels; the normalised ones are gain-free
            logit = net(xb)[:, 0, :tb.shape[1], :tb.shape[2]]
            loss = (torch.nn.functional.binary_cross_entropy_with_logits(logit, tb, reduction="none") * wb).sum() / wb.sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    net.eval()
    return net


def block_scores(net, x, d, frames, scale_in, centre=False):
    """Per dump row of `frames`: mean upsampled logit over the row's 31x31 block, or with
    `centre` the logit map sampled bilinearly at the block's centre (`examples/net_cost.rs`)."""
    import torch
    import torch.nn.functional as F

    out = {}
    with torch.no_grad():
        for f in frames:
            _, cols, rows, _ = d.ids[f]
            cols, rows = int(cols), int(rows)
            logit = net(torch.from_numpy(x[f:f + 1]))
            h, w = x.shape[2] * scale_in, x.shape[3] * scale_in
            full = F.interpolate(logit, size=(h, w), mode="bilinear", align_corners=False)
            if centre:
                c = fs.BLOCK // 2
                blocks = full[0, 0, c:rows * fs.BLOCK:fs.BLOCK, c:cols * fs.BLOCK:fs.BLOCK]
            else:
                blocks = F.avg_pool2d(full[:, :, :rows * fs.BLOCK, :cols * fs.BLOCK], fs.BLOCK)[0, 0]
            out[f] = blocks.numpy().ravel()
    s = np.zeros(len(d.rows))
    for f, grid in out.items():
        k = d.frame == f
        s[k] = grid[d.cell[k]]
    return s


def paired_bootstrap(d, base, other, reps=300):
    """The gain of `other` over `base` (obstacle recall at each resample's own 95 % grass
    threshold), frames resampled with replacement, both scored on the same resample."""
    rng = np.random.default_rng(0)
    frames = np.unique(d.frame[d.pool])
    of_frame = {f: np.where(d.pool & (d.frame == f))[0] for f in frames}

    def recall(s, pick):
        sp, y = s[pick], d.grass[pick]
        return (sp[~y] < np.quantile(sp[y], 0.05)).mean()

    gains = []
    for _ in range(reps):
        pick = np.concatenate([of_frame[f] for f in rng.choice(frames, len(frames))])
        gains.append(recall(other, pick) - recall(base, pick))
    lo, hi = np.percentile(gains, [5, 95])
    print(f"| paired frame bootstrap of the gain, a = 0.5 over the trees, w = 1, pooled OOF | - | "
          f"{np.mean(gains):+.3f} +- {np.std(gains):.3f} (90 %: {lo:+.3f}..{hi:+.3f}; "
          f"gain > 0 in {np.mean(np.array(gains) > 0):.0%}) | - |", flush=True)


def main():
    import torch

    ap = argparse.ArgumentParser()
    ap.add_argument("--dump", required=True)
    ap.add_argument("--data", default="../shared/datasets/ycor-dev")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--scale-in", type=int, default=4, choices=(4, 8, 16))
    ap.add_argument("--no-stack", action="store_true")
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--separable", action="store_true")
    ap.add_argument("--no-bn", action="store_true", help="with --separable: no batch norm")
    ap.add_argument("--stem", type=int, default=None, help="with --separable: stem channels (default: width)")
    ap.add_argument("--stack", action="store_true")
    ap.add_argument("--trees-cache", default="")
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--centre", action="store_true",
                    help="score a block by the logit at its centre, not its mean")
    a = ap.parse_args()
    torch.set_num_threads(2)
    d = fs.Dump(a.dump)
    t0 = time.time()
    x, t, wt = load_frames(d, a.data, a.scale_in)
    nframes = len(d.ids)
    frame_fold = np.full(nframes, -1)
    frame_fold[d.frame] = d.fold
    frame_test = np.zeros(nframes, bool)
    frame_test[d.frame] = d.test
    print(f"# {nframes} frames loaded in {time.time() - t0:.0f} s; input {x.shape[1:]}, target {t.shape[1:]}",
          flush=True)
    oof = np.zeros(len(d.rows))
    test_frames = np.where(frame_test)[0]
    test_sum = np.zeros(len(d.rows))
    for j in range(fs.FOLDS):
        tr = np.where(~frame_test & (frame_fold != j))[0]
        te = np.where(~frame_test & (frame_fold == j))[0]
        t1 = time.time()
        net = train(x[tr], t[tr], wt[tr], a.epochs, a.width, a.scale_in, seed=j + 100 * a.seed, tiny=("separable-no-bn" if a.no_bn else "separable") if a.separable else a.tiny, lr=a.lr, stem=a.stem)
        s = block_scores(net, x, d, te, a.scale_in, a.centre)
        oof[np.isin(d.frame, te)] = s[np.isin(d.frame, te)]
        test_sum += block_scores(net, x, d, test_frames, a.scale_in, a.centre)
        print(f"# fold {j}: {len(tr)} training frames, {time.time() - t1:.0f} s", flush=True)
    oof[d.test] = test_sum[d.test] / fs.FOLDS
    params = sum(p.numel() for p in network(x.shape[1], a.width, a.scale_in, ("separable-no-bn" if a.no_bn else "separable") if a.separable else a.tiny, a.stem).parameters())
    print(f"\n| experiment | OOF AUC | OOF obstacle recall, spread w = 0 / 1 | test obstacle / grass recall |\n"
          f"|---|---|---|---|")
    fs.report(d, f"network alone ({('separable, no batch norm, ' if a.no_bn else 'separable, ') if a.separable else 'tiny, ' if a.tiny else ''}input 1/{a.scale_in}, width {a.width}{f', stem {a.stem}' if a.stem else ''}, {params} weights, {a.epochs} epochs)", oof)
    np.save(f"/tmp/cnn_oof_s{a.seed}_{'sep_' if a.separable else 'tiny_' if a.tiny else ''}{a.scale_in}_{a.width}_{a.epochs}.npy", oof)
    if not a.no_stack:
        base = np.concatenate([d.rows[:, :fs.OWN], d.rows[:, fs.FIRST_PATCH:fs.FIRST_PATCH + fs.PATCH_LEN]], 1)
        if a.trees_cache and os.path.exists(a.trees_cache):
            trees = np.load(a.trees_cache)
        else:
            trees = fs.fit_scores(d, base, test=True)
            if a.trees_cache:
                np.save(a.trees_cache, trees)
        fs.report(d, "own + patch, trees (the base)", trees)
        for w in (0.25, 0.5, 0.75):
            fs.report(d, f"(1 - a) trees + a network, a = {w}", (1 - w) * trees + w * oof)
        paired_bootstrap(d, fs.spread_scores(d, trees, 1.0), fs.spread_scores(d, (trees + oof) / 2, 1.0))
        if a.stack:
            fs.report(d, "own + patch + the network's block score", fs.fit_scores(d, np.c_[base, oof], test=True))


if __name__ == "__main__":
    main()
