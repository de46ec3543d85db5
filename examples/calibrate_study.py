#!/usr/bin/env python3
"""Does `grassd calibrate` carry a model to a new camera from a few labelled frames? (issue 7)

The model's threshold is chosen for 95 % grass recall on the training camera; another camera
(another white balance, exposure or colour rendering) moves every block's score, and the grass
envelope vetoes grass the model never saw. `grassd calibrate` is the remedy the README points
to. This measures it on frames no model saw: ycor-dev's `grassd eval` test split (37 frames by
name hash), each rendered as if by a different camera, then, for each camera and repeat,

1. `k` frames picked at random are the new camera's labelled frames:
   `grassd calibrate --data CAL --model M --out M2`;
2. the other `37 - k` frames are scored with the model before and after:
   `grassd eval --data REST --model M|M2 --split all --json E.json`.

It reports grass and obstacle recall at the model's own threshold (what the pipeline does),
before and after, over the repeats. The frames are written to a temporary folder and deleted;
nothing of the dataset enters the project. Not part of grassd's tests (it needs the dataset).

The cameras are pixel transforms of the 8-bit RGB frame, clipped to 0..255:
- `same`: the frame as it is (the training camera; only the threshold's transfer is measured);
- `warm`: white balance off, R x 1.15, B x 0.80;
- `dark`: exposure 30 % short, every channel x 0.7;
- `vivid`: colour pushed away from grey, each pixel's channels 1.4x further from their mean
  (greener grass than YCOR's, like the demo's lawn photos).

    pip install numpy pillow
    cargo build --release
    python3 examples/calibrate_study.py --data ../shared/datasets/ycor-dev/train \
        --model fixtures/models/default.json [--frames 5] [--repeats 8] [--grassd PATH]

Measured 2026-12-24, `fixtures/models/trees.json` (then named default.json), `--frames 5`,
`10` and `20`, 8 draws each (about 5 minutes a run on 2 vCPUs), and the default at
`--frames 10`, with one network and (tenth round, 9 minutes) with two: the tables are in the
README's Accuracy section, "A model on a new camera". Its "inside calibrate's interval" column counts the draws whose
scored frames' recall fell inside the 90 % interval `calibrate` printed.
"""
import argparse
import json
import os
import random
import re
import shutil
import statistics
import subprocess
import sys
import tempfile

import numpy as np
from PIL import Image

TEST_FROM = 80  # grassd's split: FNV-1a 64 of the frame name mod 100; >= 80 is test


HELD_OUT_VETO = re.compile(r"other frames' grass: \d+ of \d+ labelled grass blocks outside \(([0-9.]+) %\)")
INTERVAL = re.compile(
    r"next frames.*: grass recall ([0-9.]+)-([0-9.]+), obstacle recall ([0-9.]+)-([0-9.]+)")


def fnv1a64(name: str) -> int:
    h = 0xCBF29CE484222325
    for b in name.encode():
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def camera(name: str, rgb: np.ndarray) -> np.ndarray:
    x = rgb.astype(np.float32)
    if name == "warm":
        x = x * np.array([1.15, 1.0, 0.80], dtype=np.float32)
    elif name == "dark":
        x = x * 0.7
    elif name == "vivid":
        m = x.mean(axis=2, keepdims=True)
        x = m + 1.4 * (x - m)
    elif name != "same":
        raise ValueError(name)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    return p.returncode, p.stdout + p.stderr


def learned_row(eval_json: str) -> dict:
    with open(eval_json) as f:
        d = json.load(f)
    rows = [c for c in d["classifiers"] if c.get("learned")]
    if len(rows) != 1:
        sys.exit(f"{eval_json}: expected one learned classifier, found {len(rows)}")
    return rows[0]


def link_frames(root: str, frames: list, dst: str):
    os.makedirs(dst)
    for f in frames:
        os.symlink(os.path.join(root, f), os.path.join(dst, f))


def summary(values):
    return (statistics.mean(values), min(values), max(values))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="ycor-dev's train folder (frame folders)")
    ap.add_argument("--model", required=True)
    ap.add_argument("--frames", type=int, default=5, help="labelled frames per calibration")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--cameras", default="same,warm,dark,vivid")
    ap.add_argument("--grassd", default="target/release/grassd")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    test = sorted(
        n
        for n in os.listdir(a.data)
        if os.path.isfile(os.path.join(a.data, n, "grass_mask.png"))
        and fnv1a64(n) % 100 >= TEST_FROM
    )
    if len(test) <= a.frames:
        sys.exit(f"{a.data}: {len(test)} test frames, need more than --frames {a.frames}")
    tmp = tempfile.mkdtemp(prefix="grassd-calibrate-study-")
    print(f"{len(test)} test frames; {a.frames} calibrate, {len(test) - a.frames} scored; "
          f"{a.repeats} repeats; model {a.model}")
    header = ("camera  before: grass / obstacle recall | after, mean [min, max] over repeats: "
              "grass recall; obstacle recall | repeats >= 0.95 grass | inside calibrate's "
              "interval: grass, obstacle | refused | held-out veto of grass, mean %")
    lines = []
    try:
        for cam in a.cameras.split(","):
            root = os.path.join(tmp, cam, "frames")
            os.makedirs(root)
            for n in test:
                src = os.path.join(a.data, n)
                os.makedirs(os.path.join(root, n))
                name = "rgb.jpg" if os.path.isfile(os.path.join(src, "rgb.jpg")) else "rgb.png"
                rgb = np.asarray(Image.open(os.path.join(src, name)).convert("RGB"))
                Image.fromarray(camera(cam, rgb)).save(os.path.join(root, n, "rgb.png"))
                os.symlink(os.path.abspath(os.path.join(src, "grass_mask.png")),
                           os.path.join(root, n, "grass_mask.png"))
            rng = random.Random(f"{a.seed}/{cam}")
            before, after, refused, inside, vetoes = [], [], 0, [0, 0], []
            for r in range(a.repeats):
                cal = sorted(rng.sample(test, a.frames))
                rest = [n for n in test if n not in cal]
                d = os.path.join(tmp, cam, f"r{r}")
                link_frames(root, cal, os.path.join(d, "cal"))
                link_frames(root, rest, os.path.join(d, "rest"))
                m2 = os.path.join(d, "model.json")
                rc, out = run([a.grassd, "calibrate", "--data", os.path.join(d, "cal"),
                               "--model", a.model, "--out", m2])
                for model, into in ((a.model, before), (m2, after)):
                    if model == m2 and rc != 0:
                        refused += 1
                        print(f"  {cam} r{r}: calibrate refused: {out.strip().splitlines()[-1]}")
                        continue
                    e = os.path.join(d, f"{len(into)}-{os.path.basename(model)}.eval.json")
                    rc2, out2 = run([a.grassd, "eval", "--data", os.path.join(d, "rest"),
                                     "--model", model, "--split", "all", "--json", e])
                    if rc2 != 0:
                        sys.exit(f"eval failed:\n{out2}")
                    row = learned_row(e)
                    into.append((row["grass_recall"], row["obstacle_recall"]))
                iv = INTERVAL.search(out)
                veto = HELD_OUT_VETO.search(out)
                if veto:
                    vetoes.append(float(veto.group(1)))
                if rc == 0 and iv:
                    g_lo, g_hi, o_lo, o_hi = map(float, iv.groups())
                    inside[0] += g_lo <= after[-1][0] <= g_hi
                    inside[1] += o_lo <= after[-1][1] <= o_hi
                elif rc == 0:
                    sys.exit(f"calibrate printed no interval:\n{out}")
                print(f"  {cam} r{r}: calibrated on {', '.join(cal)}: before "
                      f"{before[-1][0]:.3f} / {before[-1][1]:.3f}"
                      + (f", after {after[-1][0]:.3f} / {after[-1][1]:.3f}, calibrate's "
                         f"interval {g_lo:.3f}-{g_hi:.3f} / {o_lo:.3f}-{o_hi:.3f}"
                         if rc == 0 else ""))
            bg, bo = summary([g for g, _ in before]), summary([o for _, o in before])
            line = f"{cam:6}  {bg[0]:.3f} / {bo[0]:.3f}"
            if after:
                ag, ao = summary([g for g, _ in after]), summary([o for _, o in after])
                ok = sum(g >= 0.95 for g, _ in after)
                line += (f" | {ag[0]:.3f} [{ag[1]:.3f}, {ag[2]:.3f}]; {ao[0]:.3f} "
                         f"[{ao[1]:.3f}, {ao[2]:.3f}] | {ok} of {len(after)} | {inside[0]}, "
                         f"{inside[1]} of {len(after)}")
            else:
                line += " | - | - | -"
            lines.append(line + f" | {refused} | "
                         + (f"{statistics.mean(vetoes):.1f}" if vetoes else "-"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(header)
    for l in lines:
        print(l)


if __name__ == "__main__":
    main()
