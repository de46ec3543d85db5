#!/usr/bin/env python3
"""The thesis method written the usual way, with NumPy + OpenCV: the baseline grassd is measured
against (issue 8: "ten times the OpenCV way").

Same method and the same choices as grassd's `src/vision` (see its module docs): HSI hue by
eq. 3 (exact, through a table over (R-G, G-B) built with arccos once), grey pixels never grass-hued, hue window mean +- k*sigma (circular),
signed Prewitt on S = R+G+B with the border replicated, binary images |G(S)| > floor(3*t),
unconnected pixels (no 8-neighbour set) removed, per-block integer sums, the thesis statistics,
the per-identifier decisions and the weighted vote. Whole-array operations only (no Python
loops over pixels or blocks): that is what a competent NumPy/OpenCV version looks like.

    pip install numpy opencv-python-headless
    python3 benches/opencv_baseline.py [--image fixtures/replay/weed00.jpg] [--frames 500]
        [--model fixtures/models/thesis-31x31.model.json] [--check STATS.json]

Timing: one thread (cv2.setNumThreads(1); run with OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1),
each frame timed alone, median reported; the last line is `ms_per_frame=<median>` like
`grassd bench vision`. `--check` compares the block sums and votes with the JSON that
`grassd bench vision --dump-stats STATS.json` writes for the same image and model, so the
two programs are shown to compute the same thing before they are compared for speed. Give
both the same lossless image (a PNG of 640x480): JPEG decoders and resize filters differ
between OpenCV and grassd, so a JPEG gives slightly different pixels.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IDENTIFIERS = ["hue", "var_h", "var_v", "area_h", "area_v", "centroid", "mean_h", "mean_v"]
KX = np.array([[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]], np.float32)  # Prewitt, correlation
KY = KX.T.copy()
NEIGHBOURS = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], np.float32)


class Thesis:
    """Block sums, statistics and vote of the thesis method for one frame size and model."""

    def __init__(self, model, width, height):
        self.m = model
        b = model["block"]
        if model["stride"] != b:
            sys.exit("opencv_baseline: only stride == block (the thesis's grid)")
        self.block = b
        self.cols, self.rows = (width - b) // b + 1, (height - b) // b + 1
        self.threshold = math.floor(3.0 * model["edge_threshold"])
        # Local block coordinates for the moments, over the covered region.
        self.x_local32 = np.tile(np.arange(b, dtype=np.int32), self.cols)[None, :]
        self.y_local32 = np.tile(np.arange(b, dtype=np.int32), self.rows)[:, None]

    def block_sum(self, a):
        b, r, c = self.block, self.rows, self.cols
        # Rows of each block row first (contiguous), then the columns of each block.
        rows = a[: r * b, : c * b].reshape(r, b, c * b).sum(axis=1, dtype=np.int64)
        return rows.reshape(r, c, b).sum(axis=2)

    def hue_table(self):
        """Grass-hued or not, for every (R-G, G-B) in -255..=255: eq. 3-7 depend on these two
        differences only, so the per-pixel arccos becomes one table lookup (exact)."""
        m = self.m
        rg, gb = np.meshgrid(np.arange(-255, 256), np.arange(-255, 256), indexing="ij")
        rb = rg + gb
        num = 0.5 * (rg + rb).astype(np.float64)
        den = np.sqrt((rg * rg + rb * gb).astype(np.float64))
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = np.arccos(np.clip(num / den, -1.0, 1.0))
        hue = np.where(gb < 0, 2.0 * math.pi - theta, theta)
        deg = np.clip(np.trunc(180.0 * hue / math.pi), 0, 359)
        spread = np.maximum(np.maximum(np.abs(rg), np.abs(gb)), np.abs(rb))
        d = np.abs(deg - m["hue"]["mean"]) % 360.0
        d = np.minimum(d, 360.0 - d)
        ok = (d <= m["hue"]["k"] * m["hue"]["sigma"]) & (spread > m["grey_tolerance"])
        return ok.astype(np.uint8).ravel()

    def sums(self, rgb):
        if not hasattr(self, "_hue"):
            self._hue = self.hue_table()
        r, g, b = (p.astype(np.int32) for p in cv2.split(rgb))
        hue_ok = self._hue.take((r - g + 255) * 511 + (g - b + 255))
        # Prewitt on S = R+G+B, border replicated; binary images of the edge strength.
        s = (r + g + b).astype(np.float32)
        gx = cv2.filter2D(s, cv2.CV_32F, KX, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.filter2D(s, cv2.CV_32F, KY, borderType=cv2.BORDER_REPLICATE)
        t = float(self.threshold)
        bh = (cv2.absdiff(gx, 0.0) > t).astype(np.uint8)
        bv = (cv2.absdiff(gy, 0.0) > t).astype(np.uint8)
        # Unconnected pixels: no 8-neighbour set (outside the image counts as unset).
        nh = cv2.filter2D(bh, -1, NEIGHBOURS, borderType=cv2.BORDER_CONSTANT)
        nv = cv2.filter2D(bv, -1, NEIGHBOURS, borderType=cv2.BORDER_CONSTANT)
        ch = bh & (nh > 0)
        cv = bv & (nv > 0)
        comb = ch | cv
        rows, cols, blk = self.rows, self.cols, self.block
        covered = comb[: rows * blk, : cols * blk].astype(np.int32)
        return {
            "hue_grass": self.block_sum(hue_ok),
            "area_h": self.block_sum(ch),
            "area_v": self.block_sum(cv),
            "sum_gx": self.block_sum(gx.astype(np.int32)),
            "sum_gy": self.block_sum(gy.astype(np.int32)),
            "m00": self.block_sum(covered),
            "m10": self.block_sum(covered * self.x_local32),
            "m01": self.block_sum(covered * self.y_local32),
        }

    def vote(self, s):
        m, t = self.m, self.m["texture"]
        n = float(self.block * self.block)

        def accepts(name, x):
            p = t[name]
            return np.abs(x - p["mean"]) <= p["k"] * p["sigma"]

        def variance(w):
            w = w.astype(np.float64)
            return (w - w * w / n) / (n - 1.0)

        m00 = s["m00"].astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            cx, cy = s["m10"] / m00, s["m01"] / m00
        decisions = {
            "hue": s["hue_grass"] > m["hue"]["min_fraction"] * n,
            "var_h": accepts("var_h", variance(s["area_h"])),
            "var_v": accepts("var_v", variance(s["area_v"])),
            "area_h": accepts("area_h", s["area_h"].astype(np.float64)),
            "area_v": accepts("area_v", s["area_v"].astype(np.float64)),
            "centroid": (m00 > 0) & accepts("centroid_x", cx) & accepts("centroid_y", cy),
            "mean_h": accepts("mean_h", s["sum_gx"] / (3.0 * n)),
            "mean_v": accepts("mean_v", s["sum_gy"] / (3.0 * n)),
        }
        votes = np.zeros((self.rows, self.cols), np.float64)
        for name in IDENTIFIERS:
            votes += np.where(decisions[name], m["weights"][name], 0.0)
        return votes, votes > m["vote_threshold"]

    def segment(self, rgb):
        return self.vote(self.sums(rgb))


def check(thesis, rgb, path):
    with open(path) as f:
        want = json.load(f)
    grid = (want["cols"], want["rows"], want["block"])
    if grid != (thesis.cols, thesis.rows, thesis.block):
        print(f"check: {path} is for a {grid} grid (cols, rows, block), this model's is "
              f"{(thesis.cols, thesis.rows, thesis.block)}")
        return False
    sums = thesis.sums(rgb)
    votes, _ = thesis.vote(sums)
    bad = 0
    for i, cell in enumerate(want["cells"]):
        r, c = divmod(i, thesis.cols)
        for k in sums:
            if int(sums[k][r, c]) != cell[k]:
                bad += 1
                if bad <= 5:
                    print(f"cell ({c},{r}) {k}: opencv {int(sums[k][r, c])} grassd {cell[k]}")
        if abs(float(np.float32(votes[r, c])) - cell["vote"]) > 0.0:
            bad += 1
            if bad <= 5:
                print(f"cell ({c},{r}) vote: opencv {votes[r, c]} grassd {cell['vote']}")
    n = len(want["cells"])
    print(f"check against {path}: {n} cells, {bad} differing values")
    return bad == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--image", default=os.path.join(ROOT, "fixtures/replay/weed00.jpg"))
    ap.add_argument("--model", default=os.path.join(ROOT, "fixtures/models/thesis-31x31.model.json"))
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--check", metavar="STATS.json")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if bgr is None:
        sys.exit(f"opencv_baseline: cannot read {args.image}")
    if bgr.shape[:2] != (480, 640):
        bgr = cv2.resize(bgr, (640, 480), interpolation=cv2.INTER_LINEAR)
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    with open(args.model) as f:
        model = json.load(f)
    thesis = Thesis(model, 640, 480)
    if args.check and not check(thesis, rgb, args.check):
        sys.exit(1)
    for _ in range(min(20, args.frames)):
        thesis.segment(rgb)
    times = []
    for _ in range(args.frames):
        t = time.perf_counter()
        thesis.segment(rgb)
        times.append(time.perf_counter() - t)
    times.sort()
    med = times[len(times) // 2]
    print(
        f"opencv/numpy thesis method, 640x480, block {thesis.block}, one thread, {args.frames} frames "
        f"(numpy {np.__version__}, opencv {cv2.__version__}): median {med * 1e3:.3f} ms, "
        f"p10 {times[len(times) // 10] * 1e3:.3f} ms, p90 {times[len(times) * 9 // 10] * 1e3:.3f} ms"
    )
    print(f"ms_per_frame={med * 1e3:.4f}")


if __name__ == "__main__":
    main()
