//! Accuracy study of issue 7: every block classifier on the same blocks of a labelled dataset
//! (default `../shared/datasets/ycor-dev`), split BY FRAME GROUP into train / validation / test.
//!
//! Split: frame id N (from `iidNNNNNN`) belongs to group N / 20 (neighbouring frames of one
//! recording stretch are near-duplicates and must not straddle the split); the group's FNV-1a
//! hash mod 100 decides: < 60 train, < 80 validation, else test. Classifiers train on train,
//! thresholds are chosen on validation for the target grass recall (0.95), and every figure in
//! the table is measured on test. Block labels: a block is grass when ≥ 50 % of its non-ignored
//! pixels are grass; blocks with more than half their pixels ignored are skipped.
//!
//! Cost: feature extraction + scoring of every block of a 640x480 crop of the test frames, one
//! thread, median thread CPU time over 3 x 12 runs (µs per 640x480 frame).
//!
//! # Results (ycor-dev, block 31, stride 31, subsample 4; 2026-12-16, second round)
//! `cargo run --release --all-features --example accuracy_study -- --data ../shared/datasets/ycor-dev --subsample 4 --per-class 1`
//! (the machine was shared: cost is thread CPU time, inflated by other processes' cache use
//! and noisy by ±30 % between runs; the whole-step benchmark below is the cost figure. The
//! thesis row's cost is the whole thesis Segmenter, the others are features + scoring, and
//! rows using thesis statistics also run the thesis Segmenter).
//! The last row is the protocol of the default model of that round (`grassd train` with no
//! options): trees on the block's own features, trained on train + validation frames, threshold from 3-fold
//! out-of-fold scores (its "val" column is those out-of-fold figures). "trees own-block" is
//! the same classifier with the threshold chosen on the validation frames only. Trees are the
//! default parameters (depth 6, 150 rounds at 0.1, min child hessian 80) unless named;
//! "d3 r80 lr0.2" is the 2026-12-14 default. The previous default (depth 4 x 120 at
//! subsample 2, first round of 2026-12-16) read 0.958 / 0.710 / 0.834 / 0.460 / 0.929 in the
//! protocol row and 0.970 / 0.656 in "trees own-block"; the new one's protocol threshold
//! lands at 0.945 grass recall on these 26 test frames (0.950 out of fold), so part of its
//! +0.034 obstacle recall is that lower grass recall; AUC +0.004.
//!
//! ```text
//! # 150 frames from ../shared/datasets/ycor-dev (train 82, validation 42, test 26); block 31 stride 31 subsample 4; features 2.7 s
//! # blocks: train 45434 (23 % grass), validation 23255 (21 %), test 14371 (21 %)
//! # thesis vote at its own 0.5 threshold on test: grass recall 0.992, obstacle recall 0.105
//!
//! ## test split, threshold chosen on validation for grass recall >= 0.95
//! | classifier | grass recall | obstacle recall | balanced acc | grass IoU | AUC | +postfilter grass/obst recall | val grass/obst recall | µs/frame 640x480 (of which scoring) | train s |
//! |---|---|---|---|---|---|---|---|---|---|
//! | thesis vote (trained) | 0.999 | 0.002 | 0.501 | 0.211 | 0.593 |  | 1.000 / 0.004 | 481 (NaN) | 0.8 |
//! | mahalanobis thesis-stats | 0.996 | 0.109 | 0.553 | 0.230 | 0.618 | 0.996 / 0.109 | 0.950 / 0.110 | 1133 (31) | 0.0 |
//! | logistic thesis-stats | 0.996 | 0.092 | 0.544 | 0.227 | 0.651 | 0.996 / 0.092 | 0.950 / 0.087 | 1086 (13) | 0.0 |
//! | mahalanobis basic6 | 0.902 | 0.290 | 0.596 | 0.247 | 0.670 | 0.902 / 0.290 | 0.950 / 0.294 | 378 (14) | 0.0 |
//! | mahalanobis all | 0.966 | 0.264 | 0.615 | 0.257 | 0.744 | 0.966 / 0.264 | 0.950 / 0.317 | 1486 (525) | 0.0 |
//! | gauss-ratio all | 0.984 | 0.282 | 0.633 | 0.267 | 0.845 | 0.984 / 0.282 | 0.950 / 0.336 | 1991 (1044) | 0.1 |
//! | logistic own-block | 0.954 | 0.523 | 0.738 | 0.343 | 0.863 | 0.954 / 0.523 | 0.950 / 0.561 | 524 (30) | 0.4 |
//! | logistic all | 0.965 | 0.494 | 0.730 | 0.334 | 0.877 | 0.965 / 0.494 | 0.950 / 0.528 | 690 (31) | 0.7 |
//! | logistic all no-row | 0.985 | 0.313 | 0.649 | 0.276 | 0.818 | 0.985 / 0.313 | 0.950 / 0.379 | 867 (39) | 0.6 |
//! | trees own-block | 0.969 | 0.664 | 0.817 | 0.430 | 0.923 | 0.969 / 0.664 | 0.950 / 0.672 | 758 (295) | 36.2 |
//! | trees own+thesis | 0.969 | 0.649 | 0.809 | 0.419 | 0.922 | 0.969 / 0.649 | 0.950 / 0.665 | 948 (287) | 38.7 |
//! | trees all | 0.964 | 0.623 | 0.794 | 0.400 | 0.918 | 0.964 / 0.623 | 0.950 / 0.638 | 1010 (310) | 47.8 |
//! | trees own-block d3 r80 lr0.2 (previous default) | 0.969 | 0.643 | 0.806 | 0.416 | 0.920 | 0.969 / 0.643 | 0.950 / 0.646 | 732 (134) | 11.2 |
//! | trees own-block r240 lr0.08 h20 | 0.962 | 0.652 | 0.807 | 0.419 | 0.920 | 0.962 / 0.652 | 0.950 / 0.662 | 728 (263) | 25.1 |
//! | trees own-block, train+val, 3-fold threshold | 0.945 | 0.744 | 0.844 | 0.483 | 0.933 |  | 0.950 / 0.712 | 657 (280) | 124.4 |
//! ```
//! Third round (same command with `--only kfold`: the protocol row without and with the
//! neighbour spread `grassd train` now gives the trees, `vision::postfilter::NeighbourSpread`,
//! weight 1; OOF and test scores spread per frame as the pipeline does):
//! ```text
//! | trees own-block, train+val, 3-fold threshold | 0.945 | 0.744 | 0.844 | 0.483 | 0.933 |  | 0.950 / 0.712 | 933 (398) | 170.1 |
//! | trees own-block, train+val, 3-fold threshold, neighbour spread 1 | 0.945 | 0.771 | 0.858 | 0.509 | 0.938 |  | 0.950 / 0.729 | 1097 (506) | 154.8 |
//! ```
//! Fourth round (2026-12-18, same command with `--only kfold`; the own-block rows repeat the
//! third round's exactly, so the split and the protocol did not move): the block's own
//! features plus the coarse colour patch around it (`vision::coarse`: the frame shrunk 16x,
//! normalised per channel, a 6x6 patch around the block centre, 108 features), which
//! `grassd train` now builds:
//! ```text
//! | trees own-block + coarse patch, train+val, 3-fold threshold | 0.951 | 0.749 | 0.850 | 0.490 | 0.936 |  | 0.950 / 0.720 | 854 (316) | 1082.3 |
//! | trees own-block + coarse patch, train+val, 3-fold threshold, neighbour spread 1 | 0.945 | 0.775 | 0.860 | 0.513 | 0.942 |  | 0.950 / 0.737 | 758 (296) | 1303.6 |
//! ```
//! On these 26 test frames the patch adds +0.004 obstacle recall at the same grass recall (AUC
//! +0.004). The larger sample, grouped 5-fold CV over the 124 train + validation frames
//! (`--cv 1 --only "own default spread 1,own+patch default spread 0,own+patch default spread 1"`):
//! pooled out-of-fold obstacle recall at 95 % grass recall 0.714 without the spread (own:
//! 0.700) and 0.728 with it (own: 0.713), AUC 0.915 / 0.920 (own 0.910 / 0.914); per fold
//! 0.649-0.834. The trees train 5x longer (147 features instead of 39). More capacity for the
//! wider feature set does not help: min child hessian 40 gives 0.729 (AUC 0.921), 250 rounds
//! at 0.06 0.729 (0.920), against 0.728 (`--only "own+patch h40 spread 1"`,
//! `--only "own+patch r250 lr0.06 spread 1"`).
//!
//! Whole vision step with the shipped trees (`grassd bench vision --frames 3000 --model
//! fixtures/models/trees.json`, then named default.json; one thread, quiet machine): median 0.60 / 0.95 / 0.60 ms in
//! three runs (p10 0.53-0.54), the previous default (depth 4 x 120, subsample 2) 0.88 / 1.00 /
//! 0.88 ms (p10 0.82-0.83) interleaved with them.
//!
//! The grass envelope (`vision::envelope`, in every shipped model since 2026-12-22; its joint
//! bound as of 2026-12-24), fitted on each fold's training frames and on all train +
//! validation frames for the test frames, as `grassd train` does (`--only envelope`,
//! 2026-12-24, a faster host):
//! ```text
//! | trees own-block + coarse patch, train+val, 3-fold threshold, neighbour spread 1, grass envelope | 0.953 | 0.760 | 0.856 | 0.502 | 0.940 |  | 0.950 / 0.722 | 486 (126) | 420.4 |
//! ```
//! Its threshold lands at a higher grass recall on these 26 frames than the row without it
//! (0.953 against 0.945), so its obstacle recall there is lower; AUC -0.002, out of fold
//! 0.722 against 0.737.
//!
//! # Grouped cross-validation (the figures the choices were made on)
//! `cargo run --release --all-features --example accuracy_study -- --data ../shared/datasets/ycor-dev --subsample 2 --cv 1 --only "own,own d6 r100 lr0.1 h40"`
//! (`--only` takes a comma list of the config names below). Five folds over the 124
//! train + validation frames (the test frames stay out), frames grouped by id / 20 (fold
//! sizes 24 / 30 / 25 / 28 / 17 frames, 68 689 blocks); one model per fold trained on the other
//! four; the out-of-fold scores of all folds pooled; the threshold for 95 % grass recall read
//! off the pooled scores; the spread is each fold's figures at that threshold. "own" = the
//! block's own 39 features with the previous default trees (depth 3, 80 rounds at 0.2, min
//! child hessian 5); names say what differs.
//!
//! ```text
//! | config | OOF AUC | OOF obstacle recall @ grass 0.95 | per-fold obstacle recall (min..max) | per-fold grass recall (min..max) |
//! |---|---|---|---|---|
//! | own (previous default) | 0.899 | 0.668 | 0.608..0.785 | 0.895..0.985 |
//! | own+coarse (box-downsampled x2/x4/x8 gradient energy and spread) | 0.901 | 0.672 | 0.609..0.786 | 0.898..0.984 |
//! | own+col (block column) | 0.902 | 0.671 | 0.609..0.786 | 0.897..0.987 |
//! | own+allproto (all 35 prototype features) | 0.903 | 0.676 | 0.615..0.794 | 0.900..0.987 |
//! | own stacked (2nd stage on 3x3 out-of-fold scores) | 0.896 | 0.666 | 0.608..0.777 | 0.880..0.993 |
//! | own+allproto stacked | 0.901 | 0.678 | 0.619..0.791 | 0.881..0.993 |
//! | own d3 r80 h40 | 0.901 | 0.677 | 0.617..0.788 | 0.904..0.984 |
//! | own d4 r120 lr0.1 (the new default) | 0.903 | 0.685 | 0.615..0.801 | 0.896..0.983 |
//! | own+allproto d4 r120 lr0.1 | 0.906 | 0.689 | 0.623..0.804 | 0.901..0.982 |
//! | own d5 r100 lr0.1 h20 | 0.906 | 0.690 | 0.618..0.808 | 0.898..0.985 |
//! | own d5 r160 lr0.06 h20 | 0.906 | 0.691 | 0.622..0.806 | 0.897..0.983 |
//! | own d6 r100 lr0.1 h40 | 0.909 | 0.699 | 0.632..0.812 | 0.905..0.983 |
//! | own d7 r100 lr0.1 h40 | 0.911 | 0.700 | 0.630..0.812 | 0.902..0.981 |
//! | own d6 r150 lr0.1 h80 | 0.912 | 0.707 | 0.640..0.812 | 0.909..0.980 |
//! | --subsample 3: own default (then depth 4 x 120) | 0.902 | 0.684 | 0.616..0.801 | 0.895..0.984 |
//! | --subsample 3: own d6 r150 lr0.1 h80 | 0.910 | 0.700 | 0.631..0.809 | 0.903..0.980 |
//! | --subsample 4: own default (then depth 4 x 120) | 0.902 | 0.680 | 0.612..0.800 | 0.895..0.983 |
//! | --subsample 4: own d6 r150 lr0.1 h80 (the new default) | 0.910 | 0.700 | 0.631..0.808 | 0.903..0.983 |
//! ```
//! Where the errors sit (d6 r100 h40, out of fold): of the obstacles passed as grass, 14 021 of
//! 50 405 pure obstacle blocks (< 10 % grass: 27.8 %) and 1 967 of 2 708 mixed ones (10-90 %
//! grass: 72.6 %); 4.0 % of pure and 10.3 % of mixed grass blocks are missed (the previous
//! default: 28.7 % / 74.0 % passed, 4.0 % / 10.0 % missed). The failures are pure obstacle
//! blocks that look like grass to every cheap feature, not boundary blocks: a finer grid or
//! sub-block scores would not fix them.
//!
//! Choice (first round): deeper trees are the only lever that moved the pooled figure beyond
//! about ±0.01 (0.668 -> 0.685 at depth 4, 0.699 at depth 6, 0.707 at depth 6 x 150 rounds),
//! but at subsample 2 depth 6 broke the 1 ms budget (whole step 0.96-1.02 ms p10 with depth 6
//! x 100 on a loaded machine), so depth 4 x 120 shipped first. None of the prototype feature
//! groups earned its per-pixel cost (+0.004..+0.008).
//!
//! Choice (second round): subsample 3 and 4 lose nothing measurable against 2 (rows above:
//! 0.700 / 0.700 against 0.707 for depth 6 x 150, within the ±0.01 these figures move by),
//! and at 4 the per-pixel pass is a quarter of subsample 2's, which pays for the depth-6 x 150
//! trees: the default is now subsample 4 with depth 6 x 150 (min child hessian 80), faster
//! than the first round's default in the same runs (see "Measured numbers" in README). The
//! feature set is unchanged, so older model files load and score as before.
//!
//! Choice (third round): the LightGBM screen's one lead, a one-sided neighbour spread of
//! scores (`examples/feature_screen.py`: 0.700 -> 0.717), is built: `grassd train` gives
//! trees weight 1, and training, eval and calibrate score whole frame grids. By this CV
//! (`--only "own default spread 0.5,own default spread 1,own default spread 2"`): weight 0.5 / 1 / 2 give
//! pooled out-of-fold obstacle recall 0.712 / 0.713 / 0.713 (AUC 0.914; per fold 0.639-0.820)
//! against 0.700 (AUC 0.910) without, at subsample 4. Weight 1 is the middle of that plateau.
//!
//! Where the threshold comes from (`--cv 1` prints it per config): the grass misses that set
//! the 95 % grass-recall threshold are concentrated: 6 of 124 frames hold half of the 778
//! missed grass blocks (subsample 4, depth 4 x 120; iid000089 122 of its 146 grass blocks,
//! iid001160 71 / 172, iid001164 71 / 131, iid001156 53 / 99, iid000732 46 / 246). Looking at
//! them: YCOR's "traversable grass" there is brown leaf litter on an autumn forest floor
//! (iid000089) and dark, sparse ground beside a rough trail (iid001156-iid001164), which look
//! like the trails they border. To keep 95 % of such "grass", the threshold has to pass leaf-
//! covered trails and bare ground too: that, not the classifier, is most of the gap to the
//! 80 % target (grass and obstacle blocks have the same median chromaticity g, 0.345).
//!
//! Other runs (same split unless said; "trees" = trees own-block, threshold on validation):
//! - (first round, depth 3 x 80) subsample 1 / 3 / 4: obstacle recall 0.646 / 0.655 / 0.634
//!   (2: 0.637): split noise; the cost falls with fewer pixels;
//! - block 32 stride 16 (overlapping, 4x the blocks): 0.610, training 277 s; no gain here;
//! - grid-context features (`nb_*`, `rowrel_*`, in "trees all"): no gain; thesis statistics
//!   as extra features ("own+thesis"): no gain with the new trees (+0.02 with the previous
//!   ones) at twice the cost; thesis statistics alone: 0.1;
//! - training without mixed blocks (`--train-margin 0.25`): 0.656, no gain;
//! - a learned RGB colour table (5 bits per channel, p(grass | colour) summarised per block):
//!   0.665, +0.03, not adopted (a 32k-entry table in the model file for a gain within noise);
//! - the ungrouped split of `grassd train/eval` (`STUDY_SPLIT_BY_FRAME=1`): trees 0.717 on
//!   test: neighbouring near-duplicate frames across the split flatter every figure;
//! - prototype features (`PROTO_NAMES`, computed naively in this example, grouped CV above):
//!   coarse texture (box-downsampled S at 2x / 4x / 8x: mean gradient |gx|+|gy| and spread per
//!   block, both over the block's mean intensity), gradient-orientation histograms at 2x and
//!   4x (4 bins, magnitude-weighted), dark / bright pixel fractions (< 0.5 x frame mean,
//!   < 0.6 x and > 1.5 x block mean), a 5-bin intensity histogram relative to the frame mean,
//!   a 4-bin (2G-R-B)/S histogram, a 3x3 chromaticity (r, g) histogram, the block column:
//!   together +0.008 at depth 3, +0.004 at depth 4; not adopted;
//! - second round, screened with LightGBM on the same folds (`examples/feature_screen.py`,
//!   its docs hold the table): capacity saturates near 0.70 (63 leaves x 400 rounds: 0.697;
//!   over all 91 candidate columns: 0.713); learned per-pixel evidence tables (RGB colour,
//!   local binary patterns, joint) 0.683..0.688; frame-level colour means 0.678; a one-sided
//!   neighbour spread of scores 0.717 (not built: needs grid-aware training and calibration);
//! - fourth round, screened with LightGBM (`examples/feature_screen.py`, dump at subsample
//!   4; pooled OOF obstacle recall without / with the spread, own features 0.695 / 0.708):
//!   coarse colour patches 1/8 x 12x12 0.716 / 0.730, 1/16 x 6x6 0.711 / 0.728 (built, as
//!   the cheaper), 1/8 x 8x8 0.712 / 0.723, 1/16 x 8x8 0.712 / 0.724; wider windows do
//!   not add (1/16 x 12x12 0.716 / 0.727, 1/32 x 6x6 0.706 / 0.721, 1/32 x 4x4 0.711 /
//!   0.724); an auto-context second stage on out-of-fold scores (nested folds; neighbour mean / min / max at radius 1-3,
//!   row and column means, frame score quantiles, rank in frame): 0.678-0.708 with the
//!   spread's information already in it, i.e. no better than the spread; 3x3 / 5x5
//!   neighbour means of the own features 0.704 / 0.703 (with spread 0.710 / 0.703);
//!   frames weighted equally 0.696 / 0.710; obstacles weighted 2x 0.693 / 0.707; a 64-32 MLP
//!   on the 1/8 patch alone 0.540; multi-class trees on YCOR's classes (grass, trails +
//!   puddle, obstacle, low vegetation, high vegetation, sky; grass score = log p(grass) −
//!   log p(rest)): 0.708 / 0.725, but on the test split 0.749 at grass 0.955 against binary
//!   0.741 at 0.960 (within noise), for 6x the trees per round: not adopted;
//! - fifth round, screened with LightGBM on own features + grassd's patch (`examples/feature_screen.py
//!   --only channels,labels,blend,prototype,flip,curve,bootstrap`; base 0.712 / 0.728): more
//!   coarse channels (excess green, gradient magnitude, tile intensity std) 0.724-0.728 with
//!   the spread; soft labels 0.728, mixed blocks left out 0.717, purity weights 0.722; blends
//!   with a logistic regression 0.722 and below; a second stage over each block minus its
//!   frame's grass prototype 0.712-0.733 depending on the prototype's weights (noise, not a
//!   feature); mirrored-patch augmentation 0.724, scores averaged over the frame and its
//!   mirror 0.727; none adopted. A frame bootstrap puts one
//!   standard error at 0.024 on the pooled 124 frames and 0.038 on the 26 test frames, and a
//!   learning curve over all 150 frames (~60 / ~90 / ~120 training frames per fold: 0.711 /
//!   0.741 / 0.746) flattens: more frames of the same kind would not reach 0.80;
//! - sixth round, a convolutional network over the whole frame (`examples/cnn_screen.py`,
//!   PyTorch, trained from scratch on the masks' dense labels, same folds and blocks): alone
//!   0.716 without the spread (trees 0.712), so no better; averaged with the trees (a = 0.5)
//!   0.756 with the spread, test 0.810 at grass 0.962 (177 M multiply-adds per 640x480
//!   frame); a depthwise-separable one of 5 921 weights (10.4 M) averaged 0.746 / 0.748 in
//!   two seeds, test 0.800 / 0.953 and 0.809 / 0.951, gain over the trees +0.020 +- 0.012
//!   (paired frame bootstrap), without batch norm 0.730; as a tree feature instead 0.719.
//!   The lead for the issue; not built: it needs training in Rust, and its forward pass
//!   (`examples/net_cost.rs`: 0.55-0.58 ms per 640x480 frame with AVX2 + FMA kernels) with
//!   the trees' 0.45 ms sits at the 1 ms budget;
//! - seventh round, the sixth round's separable network trained in Rust (`vision::net`, by
//!   the default protocol: three fold networks for the 3-fold threshold, one on all 124
//!   train + validation frames for the test frames, 100 epochs, block score = the logit at
//!   the block centre; `--only network [--net-seed S] [--net-epochs N] [--net-blend A]`,
//!   2026-12-18, seed 0, 96 min on a shared machine of which the trees ~80): alone, test
//!   grass 0.973 / obstacle 0.703, AUC 0.939 (3-fold OOF 0.950 / 0.658); averaged with the
//!   default trees (a = 0.5, then the spread) test 0.963 / 0.779, balanced accuracy 0.871,
//!   grass IoU 0.528, AUC 0.951, against the trees' 0.945 / 0.775 / AUC 0.942, but 3-fold OOF
//!   0.950 / 0.725 against the trees' 0.737 (each fold network sees only ~83 frames). So it
//!   reproduces PyTorch's gain on the test frames (AUC +0.009, more obstacles rejected at
//!   higher grass recall) while the out-of-fold threshold figure does not move: one seed, not
//!   adopted yet;
//! - per YCOR class, fourth round (LightGBM, own features, pooled OOF at the 95 % threshold):
//!   obstacle recall smooth trail 0.740 (of 6 596 blocks), rough trail 0.549 (7 754), high
//!   vegetation 0.715 (27 573: the most missed blocks, 7 854), low vegetation 0.161 (3 595),
//!   "obstacle" 0.818 (198), sky 0.995;
//! - stacking (a second, 40-round tree stage over the block's own out-of-fold score, the
//!   mean / min / max of its 8 neighbours' scores, the scores above and below, the row):
//!   -0.002 (own), +0.002 (own+allproto); not adopted;
//! - per YCOR class at the operating point, second round (`--subsample 4 --per-class 1`,
//!   "trees own-block", depth 6 x 150): 96.5 % of low vegetation, 72.8 % of "obstacle",
//!   smooth / rough trail 41.8 / 34.2 %, high vegetation 27.4 %, sky 9.1 % pass as grass;
//!   grass recall by image-row sixth from the top 39 / 96 / 98 / 99.8 / 98.6 % (no grass in
//!   the top sixth);
//! - per YCOR class at the operating point (`--per-class 1`, "trees own-block"): 97 % of
//!   "non-traversable low vegetation" (previous default 97 %) and 84 % of "obstacle" (86 %)
//!   blocks pass as grass, smooth / rough trail 38 / 39 % (40 / 43 %), high vegetation 28 %
//!   (30 %), sky 9 % (7 %); in the lowest sixth of the image (most grass) 49 % of obstacles
//!   pass (54 %). (Depth 6 x 100: "obstacle" 78 %, low vegetation 97 %.)
//! - the post-filter flipped no test block at the levels chosen on validation (no isolated
//!   obstacle cell among confident grass occurs at 31x31 on these frames): it is a safe no-op.
//!
//! ```text
//! cargo run --release --all-features --example accuracy_study -- [--data DIR] [--block 31]
//!     [--stride 31] [--target 0.95] [--json OUT.json] [--subsample 1] [--only NAME-PART]
//!     [--per-class 1] [--train-margin 0.25] [--cv 1 [--cv-folds 5] [--only NAME,NAME]]
//! cargo run --release --example accuracy_study -- --bench-model fixtures/models/default.json
//! ```
//! With `STUDY_DUMP=FILE` in the environment the study only writes every cell's row (frame
//! index, cell index, grass fraction or NaN, then the DIM columns; little-endian f32) to FILE
//! and frame ids to FILE.ids, for `examples/feature_screen.py`.
//! `--cv 1` runs the grouped cross-validation configs instead of the table (`--only` then
//! names configs exactly, comma-separated). `--bench-model` times the whole vision step (`Segmenter::segment`) with a model file on the
//! 640x480 replay fixtures instead of running the study.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use grassd::frame::{load_mask, load_rgb, RgbImage};
use grassd::vision::classifier::{
    BlockSet, Classifier, GaussianRatio, Logistic, Mahalanobis, Samples, TreeParams, Trees,
};
use grassd::vision::envelope::{Checker, GrassEnvelope};
use grassd::vision::features::{
    FeatureConfig, FeatureExtractor, FEATURE_NAMES, FIRST_CONTEXT_FEATURE, FIRST_PATCH_FEATURE,
    NUM_FEATURES,
};
use grassd::vision::net::{self, Example, Net, TrainParams as NetParams, Trainer};
use grassd::vision::operating_point::{self, metrics_at, roc_auc, Metrics};
use grassd::vision::postfilter::{NeighbourSpread, PostFilter};
use grassd::vision::stats::{self as thesis_stats, BlockStats, Features};
use grassd::vision::{dataset::Truth, train as thesis_train, BlockGrid, Model, Segmenter};

/// The thesis statistics appended to every block row (from `vision`'s Segmenter).
const THESIS_NAMES: [&str; 9] = [
    "t_hue_fraction",
    "t_var_h",
    "t_var_v",
    "t_area_h",
    "t_area_v",
    "t_centroid_x",
    "t_centroid_y",
    "t_mean_h",
    "t_mean_v",
];
/// The trees' parameters before the grouped-CV study of 2026-12-16 (the old default).
const PREVIOUS_TREES: TreeParams = TreeParams {
    rounds: 80,
    depth: 3,
    learning_rate: 0.2,
    lambda: 1.0,
    min_child_hessian: 5.0,
};

/// Width of a block row: own features + thesis statistics + prototype features.
const DIM: usize = NUM_FEATURES + THESIS_NAMES.len() + PROTO_N;

/// Writes the thesis statistics of one block (normalised to about 0..1) into `out`.
fn thesis_row(s: &BlockStats, block: usize, out: &mut [f32]) {
    let n = block * block;
    let f = Features::from_stats(s, n);
    let (cx, cy) = f
        .centroid
        .map(|(x, y)| (x / block as f64, y / block as f64))
        .unwrap_or((-1.0, -1.0));
    let v = [
        f.hue_fraction,
        f.var_h * 4.0,
        f.var_v * 4.0,
        f.area_h / n as f64,
        f.area_v / n as f64,
        cx,
        cy,
        f.mean_h / 255.0,
        f.mean_v / 255.0,
    ];
    for (o, x) in out.iter_mut().zip(v) {
        *o = x as f32;
    }
}

/// Per-frame machinery producing DIM-wide block rows.
struct RowMaker {
    fx: FeatureExtractor,
    seg: Segmenter,
    own: Vec<f32>,
}

impl RowMaker {
    fn new(w: usize, h: usize, args: &Args, cfg: FeatureConfig) -> anyhow::Result<Self> {
        let fx = FeatureExtractor::new(w, h, args.block, args.stride, cfg)?;
        let mut model = Model::thesis_default();
        model.block = args.block;
        model.stride = args.stride;
        let seg = Segmenter::new(&model, w, h)?;
        let own = vec![0f32; fx.output_len()];
        Ok(Self { fx, seg, own })
    }

    /// Fills `rows` (cells x DIM); thesis statistics only when `thesis` is set (else zeros).
    fn rows(&mut self, img: &RgbImage, thesis: bool, rows: &mut [f32]) -> anyhow::Result<()> {
        self.fx.extract(img.view(), &mut self.own)?;
        if thesis {
            self.seg.compute_stats(img.view())?;
        }
        let block = self.fx.layout().block;
        for (i, row) in rows.chunks_exact_mut(DIM).enumerate() {
            row[..NUM_FEATURES]
                .copy_from_slice(&self.own[i * NUM_FEATURES..(i + 1) * NUM_FEATURES]);
            if thesis {
                thesis_row(&self.seg.stats()[i], block, &mut row[NUM_FEATURES..]);
            }
        }
        Ok(())
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Part {
    Train,
    Validation,
    Test,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The split rule stated in the module docs.
fn part_of(frame_id: &str) -> Part {
    if std::env::var_os("STUDY_SPLIT_BY_FRAME").is_some() {
        // vision::dataset::split_of: FNV-1a of the frame name, no grouping.
        return match fnv1a(frame_id.as_bytes()) % 100 {
            0..=59 => Part::Train,
            60..=79 => Part::Validation,
            _ => Part::Test,
        };
    }
    let n: u64 = frame_id
        .trim_start_matches("iid")
        .parse()
        .unwrap_or_else(|_| fnv1a(frame_id.as_bytes()));
    let group = n / 20;
    match fnv1a(&group.to_le_bytes()) % 100 {
        0..=59 => Part::Train,
        60..=79 => Part::Validation,
        _ => Part::Test,
    }
}

/// One frame's blocks: features of every cell, label of every cell (None = skipped).
struct FrameBlocks {
    id: String,
    part: Part,
    cols: usize,
    rows: usize,
    features: Vec<f32>,
    labels: Vec<Option<bool>>,
    /// Grass fraction of each labelled cell's non-ignored pixels.
    fractions: Vec<Option<f32>>,
    thesis: Vec<BlockStats>,
    mask: grassd::frame::GrayImage,
    /// The frame as `vision::net` sees it, and its dense target.
    net: Example,
}

/// Per cell: `None` when skipped, else the grass fraction of its non-ignored pixels.
fn block_labels(
    mask: &[u8],
    width: usize,
    block: usize,
    stride: usize,
    cols: usize,
    rows: usize,
) -> Vec<Option<f32>> {
    let mut out = Vec::with_capacity(cols * rows);
    for r in 0..rows {
        for c in 0..cols {
            let (mut grass, mut other, mut ignored) = (0usize, 0usize, 0usize);
            for y in r * stride..r * stride + block {
                for &m in &mask[y * width + c * stride..y * width + c * stride + block] {
                    match m {
                        192..=255 => grass += 1,
                        64..=191 => ignored += 1,
                        _ => other += 1,
                    }
                }
            }
            out.push(if ignored * 2 > block * block {
                None
            } else {
                Some(grass as f32 / (grass + other).max(1) as f32)
            });
        }
    }
    out
}

struct Args {
    data: PathBuf,
    block: usize,
    stride: usize,
    target: f64,
    subsample: usize,
    json: Option<PathBuf>,
    /// Only classifiers whose name contains this.
    only: Option<String>,
    /// Print, per YCOR class, the share of test blocks called grass.
    per_class: bool,
    /// Leave training blocks with a grass fraction within this of 0.5 out.
    train_margin: f32,
    /// Only time `Segmenter::segment` with this model file on the 640x480 replay fixtures.
    bench_model: Option<PathBuf>,
    /// Run the grouped cross-validation experiments instead of the table.
    cv: bool,
    cv_folds: usize,
    /// The `network` rows: epochs, blend weight, seed.
    net_epochs: usize,
    net_blend: f32,
    net_seed: u64,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut a = Args {
        data: PathBuf::from("../shared/datasets/ycor-dev"),
        block: 31,
        stride: 31,
        target: operating_point::DEFAULT_GRASS_RECALL,
        subsample: 1,
        json: None,
        only: None,
        per_class: false,
        train_margin: 0.0,
        bench_model: None,
        cv: false,
        cv_folds: 5,
        net_epochs: NetParams::default().epochs,
        net_blend: 0.5,
        net_seed: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let v = it.next().with_context(|| format!("{k} needs a value"))?;
        match k.as_str() {
            "--data" => a.data = v.into(),
            "--block" => a.block = v.parse()?,
            "--stride" => a.stride = v.parse()?,
            "--target" => a.target = v.parse()?,
            "--subsample" => a.subsample = v.parse()?,
            "--json" => a.json = Some(v.into()),
            "--only" => a.only = Some(v),
            "--per-class" => a.per_class = v == "1",
            "--train-margin" => a.train_margin = v.parse()?,
            "--bench-model" => a.bench_model = Some(v.into()),
            "--cv" => a.cv = v == "1",
            "--cv-folds" => a.cv_folds = v.parse()?,
            "--net-epochs" => a.net_epochs = v.parse()?,
            "--net-blend" => a.net_blend = v.parse()?,
            "--net-seed" => a.net_seed = v.parse()?,
            _ => bail!("unknown option {k}"),
        }
    }
    Ok(a)
}

fn load_frames(args: &Args, cfg: FeatureConfig) -> anyhow::Result<Vec<FrameBlocks>> {
    let train = args.data.join("train");
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&train)
        .with_context(|| format!("reading {}", train.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("grass_mask.png").exists())
        .collect();
    dirs.sort();
    let mut frames = Vec::new();
    let mut maker: Option<RowMaker> = None;
    for dir in dirs {
        let id = dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let img = load_rgb(&dir.join("rgb.jpg"))?;
        let mask = load_mask(&dir.join("grass_mask.png"))?;
        if (mask.width, mask.height) != (img.width, img.height) {
            bail!("{}: mask size differs from image", dir.display());
        }
        let m = match &mut maker {
            Some(m) if m.fx.layout().width == img.width && m.fx.layout().height == img.height => m,
            _ => maker.insert(RowMaker::new(img.width, img.height, args, cfg)?),
        };
        let l = m.fx.layout();
        let mut features = vec![0f32; l.cells() * DIM];
        m.rows(&img, true, &mut features)?;
        let mut proto = vec![0f32; l.cells() * PROTO_N];
        proto_features(&img, l.block, l.stride, &mut proto);
        for (row, p) in features
            .chunks_exact_mut(DIM)
            .zip(proto.chunks_exact(PROTO_N))
        {
            row[PROTO_AT..].copy_from_slice(p);
        }
        let fractions = block_labels(&mask.data, img.width, l.block, l.stride, l.cols, l.rows);
        let net = Example {
            input: net::net_input(&img.data, img.width, img.height)
                .with_context(|| format!("{}: too small for the network", dir.display()))?,
            target: net::Target::from_mask(&mask.data, img.width, img.height),
        };
        let labels = fractions.iter().map(|f| f.map(|g| g >= 0.5)).collect();
        frames.push(FrameBlocks {
            part: part_of(&id),
            id,
            cols: l.cols,
            rows: l.rows,
            features,
            labels,
            fractions,
            thesis: m.seg.stats().to_vec(),
            mask,
            net,
        });
    }
    Ok(frames)
}

/// Labelled blocks of one part as a flat matrix.
/// With `margin > 0`, blocks whose grass fraction is within `margin` of 0.5 are left out
/// (used for training only: mixed blocks carry label noise).
fn gather(frames: &[FrameBlocks], part: Part, margin: f32) -> (Vec<f32>, Vec<bool>) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for f in frames.iter().filter(|f| f.part == part) {
        for (i, l) in f.labels.iter().enumerate() {
            if f.fractions[i].is_some_and(|q| (q - 0.5).abs() < margin) {
                continue;
            }
            if let Some(g) = l {
                x.extend_from_slice(&f.features[i * DIM..(i + 1) * DIM]);
                y.push(*g);
            }
        }
    }
    (x, y)
}

struct Row {
    name: String,
    test: Metrics,
    test_auc: f64,
    val: Metrics,
    threshold: f32,
    filtered: Option<Metrics>,
    cost_us: f64,
    /// Part of `cost_us` spent scoring (the rest is features).
    score_us: f64,
    train_s: f64,
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    if let Some(m) = &args.bench_model {
        return bench_model(m);
    }
    // The coarse patch is computed for every row (only the default's features read it; its
    // ~0.07 ms per frame is in every row's cost).
    let cfg = FeatureConfig {
        subsample: args.subsample,
        coarse_patch: true,
        ..FeatureConfig::default()
    };
    let t0 = Instant::now();
    let frames = load_frames(&args, cfg)?;
    if let Some(out) = std::env::var_os("STUDY_DUMP") {
        // Research dump: per labelled-or-not cell, frame index, cell index, grass fraction
        // (NaN = skipped) and the DIM-wide row, as little-endian f32.
        let mut bytes = Vec::new();
        let mut ids = format!("columns {}\n", DIM + 3);
        for (fi, f) in frames.iter().enumerate() {
            ids.push_str(&format!("{} {} {} {:?}\n", f.id, f.cols, f.rows, f.part));
            for (i, row) in f.features.chunks_exact(DIM).enumerate() {
                let q = f.fractions[i].unwrap_or(f32::NAN);
                for v in [fi as f32, i as f32, q].iter().chain(row) {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        std::fs::write(&out, bytes)?;
        std::fs::write(format!("{}.ids", out.to_string_lossy()), ids)?;
        println!("# dumped {} columns per cell", DIM + 3);
        return Ok(());
    }
    let count = |p: Part| frames.iter().filter(|f| f.part == p).count();
    println!(
        "# {} frames from {} (train {}, validation {}, test {}); block {} stride {} subsample {}; features {:.1} s",
        frames.len(),
        args.data.display(),
        count(Part::Train),
        count(Part::Validation),
        count(Part::Test),
        args.block,
        args.stride,
        args.subsample,
        t0.elapsed().as_secs_f64()
    );
    let (xtr, ytr) = gather(&frames, Part::Train, args.train_margin);
    let (xva, yva) = gather(&frames, Part::Validation, 0.0);
    let (xte, yte) = gather(&frames, Part::Test, 0.0);
    let grass_frac = |y: &[bool]| y.iter().filter(|&&g| g).count() as f64 / y.len().max(1) as f64;
    println!(
        "# blocks: train {} ({:.0} % grass), validation {} ({:.0} %), test {} ({:.0} %)",
        ytr.len(),
        100.0 * grass_frac(&ytr),
        yva.len(),
        100.0 * grass_frac(&yva),
        yte.len(),
        100.0 * grass_frac(&yte)
    );
    let str_ = Samples::new(&xtr, DIM, &ytr)?;
    if args.cv {
        let own: Vec<usize> = (0..FIRST_CONTEXT_FEATURE).collect();
        let pidx = |names: &[&str]| -> Vec<usize> {
            names
                .iter()
                .map(|n| PROTO_AT + PROTO_NAMES.iter().position(|f| f == n).expect("proto name"))
                .collect()
        };
        let with = |extra: Vec<usize>| -> Vec<usize> { own.iter().copied().chain(extra).collect() };
        let coarse = pidx(&PROTO_NAMES[0..6]);
        let ori = pidx(&PROTO_NAMES[6..14]);
        let dark = pidx(&PROTO_NAMES[14..22]);
        let exgh = pidx(&PROTO_NAMES[22..26]);
        let chh = pidx(&PROTO_NAMES[26..35]);
        let all_p: Vec<usize> = (PROTO_AT..DIM - 1).collect();
        // The CV names' parameters are relative to the previous default (depth 3, 80 rounds
        // at rate 0.2, min child hessian 5), so the figures stay comparable.
        let d = PREVIOUS_TREES;
        let cfg = |name: &str, features: Vec<usize>, params: TreeParams, stack: bool| CvConfig {
            name: name.into(),
            features,
            params,
            stack,
            spread: 0.0,
        };
        let col = vec![PROTO_AT + PROTO_N - 1];
        let cfgs = vec![
            cfg("own", own.clone(), d, false),
            cfg("own+coarse", with(coarse.clone()), d, false),
            cfg("own+ori", with(ori.clone()), d, false),
            cfg("own+dark/ihist", with(dark.clone()), d, false),
            cfg("own+exg-hist", with(exgh.clone()), d, false),
            cfg("own+chroma-hist", with(chh.clone()), d, false),
            cfg("own+allproto", with(all_p.clone()), d, false),
            cfg("own+col", with(col.clone()), d, false),
            cfg("own stacked", own.clone(), d, true),
            cfg("own+allproto stacked", with(all_p.clone()), d, true),
            cfg(
                "own r160 lr0.1",
                own.clone(),
                TreeParams {
                    rounds: 160,
                    learning_rate: 0.1,
                    ..d
                },
                false,
            ),
            cfg(
                "own d4 r120 lr0.1",
                own.clone(),
                TreeParams {
                    rounds: 120,
                    depth: 4,
                    learning_rate: 0.1,
                    ..d
                },
                false,
            ),
            cfg(
                "own d5 r100 lr0.1 h20",
                own.clone(),
                TreeParams {
                    rounds: 100,
                    depth: 5,
                    learning_rate: 0.1,
                    min_child_hessian: 20.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own d3 r80 h40",
                own.clone(),
                TreeParams {
                    min_child_hessian: 40.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own d6 r100 lr0.1 h40",
                own.clone(),
                TreeParams {
                    rounds: 100,
                    depth: 6,
                    learning_rate: 0.1,
                    min_child_hessian: 40.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own d5 r160 lr0.06 h20",
                own.clone(),
                TreeParams {
                    rounds: 160,
                    depth: 5,
                    learning_rate: 0.06,
                    min_child_hessian: 20.0,
                    ..d
                },
                false,
            ),
            cfg("own default", own.clone(), TreeParams::default(), false),
            cfg(
                "own d7 r100 lr0.1 h40",
                own.clone(),
                TreeParams {
                    rounds: 100,
                    depth: 7,
                    learning_rate: 0.1,
                    min_child_hessian: 40.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own d6 r150 lr0.1 h80",
                own.clone(),
                TreeParams {
                    rounds: 150,
                    depth: 6,
                    learning_rate: 0.1,
                    min_child_hessian: 80.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own d5 r100 lr0.1 h20 l10",
                own.clone(),
                TreeParams {
                    rounds: 100,
                    depth: 5,
                    learning_rate: 0.1,
                    min_child_hessian: 20.0,
                    lambda: 10.0,
                },
                false,
            ),
            cfg(
                "own+col d5 r100 lr0.1 h20",
                with(col.clone()),
                TreeParams {
                    rounds: 100,
                    depth: 5,
                    learning_rate: 0.1,
                    min_child_hessian: 20.0,
                    ..d
                },
                false,
            ),
            cfg(
                "own+allproto d4 r120 lr0.1",
                with(all_p.clone()),
                TreeParams {
                    rounds: 120,
                    depth: 4,
                    learning_rate: 0.1,
                    ..d
                },
                false,
            ),
        ];
        let mut cfgs = cfgs;
        for w in [0.5, 1.0, 2.0] {
            cfgs.push(CvConfig {
                name: format!("own default spread {w}"),
                spread: w,
                ..cfg("", own.clone(), TreeParams::default(), false)
            });
        }
        // The fourth round: own features + the coarse colour patch (`grassd train`'s default).
        let patch = grassd::vision::classifier::ClassifierKind::Trees.default_features();
        for w in [0.0, 1.0] {
            cfgs.push(CvConfig {
                name: format!("own+patch default spread {w}"),
                spread: w,
                ..cfg("", patch.clone(), TreeParams::default(), false)
            });
        }
        // With 147 features the trees may want other capacity than with 39.
        for (name, params) in [
            (
                "own+patch h40 spread 1",
                TreeParams {
                    min_child_hessian: 40.0,
                    ..TreeParams::default()
                },
            ),
            (
                "own+patch r250 lr0.06 spread 1",
                TreeParams {
                    rounds: 250,
                    learning_rate: 0.06,
                    ..TreeParams::default()
                },
            ),
        ] {
            cfgs.push(CvConfig {
                name: name.into(),
                spread: 1.0,
                ..cfg("", patch.clone(), params, false)
            });
        }
        return run_cv(&args, &frames, &cfgs);
    }

    // The table's sets: own features and thesis statistics, never the prototype columns.
    // (The coarse patch is only in the default's rows, so these stay comparable with earlier
    // rounds.)
    let all: Vec<usize> = (0..FIRST_PATCH_FEATURE)
        .chain(NUM_FEATURES..PROTO_AT)
        .collect();
    let no_row: Vec<usize> = (1..FIRST_PATCH_FEATURE)
        .chain(NUM_FEATURES..PROTO_AT)
        .collect();
    let thesis7: Vec<usize> = (NUM_FEATURES..PROTO_AT).collect();
    let own_thesis: Vec<usize> = (0..FIRST_CONTEXT_FEATURE)
        .chain(NUM_FEATURES..PROTO_AT)
        .collect();
    let own: Vec<usize> = (0..FIRST_CONTEXT_FEATURE).collect();
    let idx = |names: &[&str]| -> Vec<usize> {
        names
            .iter()
            .map(|n| {
                FEATURE_NAMES
                    .iter()
                    .position(|f| f == n)
                    .expect("feature name")
            })
            .collect()
    };
    let colour_basic = idx(&[
        "chroma_r",
        "chroma_g",
        "exg",
        "intensity",
        "edge_x",
        "edge_y",
    ]);

    type Trainer<'a> = Box<dyn Fn() -> anyhow::Result<Classifier> + 'a>;
    let candidates: Vec<(&str, Trainer)> = vec![
        (
            "mahalanobis thesis-stats",
            Box::new(|| {
                Ok(Classifier::Mahalanobis(Mahalanobis::train(
                    &str_, &thesis7,
                )?))
            }),
        ),
        (
            "logistic thesis-stats",
            Box::new(|| {
                Ok(Classifier::Logistic(Logistic::train(
                    &str_, &thesis7, 1.0, true,
                )?))
            }),
        ),
        (
            "mahalanobis basic6",
            Box::new(|| {
                Ok(Classifier::Mahalanobis(Mahalanobis::train(
                    &str_,
                    &colour_basic,
                )?))
            }),
        ),
        (
            "mahalanobis all",
            Box::new(|| Ok(Classifier::Mahalanobis(Mahalanobis::train(&str_, &all)?))),
        ),
        (
            "gauss-ratio all",
            Box::new(|| {
                Ok(Classifier::GaussianRatio(GaussianRatio::train(
                    &str_, &all,
                )?))
            }),
        ),
        (
            "logistic own-block",
            Box::new(|| {
                Ok(Classifier::Logistic(Logistic::train(
                    &str_, &own, 1.0, true,
                )?))
            }),
        ),
        (
            "logistic all",
            Box::new(|| {
                Ok(Classifier::Logistic(Logistic::train(
                    &str_, &all, 1.0, true,
                )?))
            }),
        ),
        (
            "logistic all no-row",
            Box::new(|| {
                Ok(Classifier::Logistic(Logistic::train(
                    &str_, &no_row, 1.0, true,
                )?))
            }),
        ),
        (
            "trees own-block",
            Box::new(|| {
                Ok(Classifier::Trees(Trees::train(
                    &str_,
                    &own,
                    TreeParams::default(),
                )?))
            }),
        ),
        (
            "trees own+thesis",
            Box::new(|| {
                Ok(Classifier::Trees(Trees::train(
                    &str_,
                    &own_thesis,
                    TreeParams::default(),
                )?))
            }),
        ),
        (
            "trees all",
            Box::new(|| {
                Ok(Classifier::Trees(Trees::train(
                    &str_,
                    &all,
                    TreeParams::default(),
                )?))
            }),
        ),
        (
            "trees own-block d3 r80 lr0.2 (previous default)",
            Box::new(|| {
                Ok(Classifier::Trees(Trees::train(
                    &str_,
                    &own,
                    PREVIOUS_TREES,
                )?))
            }),
        ),
        (
            "trees own-block r240 lr0.08 h20",
            Box::new(|| {
                let p = TreeParams {
                    rounds: 240,
                    learning_rate: 0.08,
                    min_child_hessian: 20.0,
                    ..PREVIOUS_TREES
                };
                Ok(Classifier::Trees(Trees::train(&str_, &own, p)?))
            }),
        ),
    ];

    // 640x480 crops of the test frames for the cost measurement.
    let crops = cost_crops(&args, &frames)?;
    let mut rows = Vec::new();
    if args
        .only
        .as_ref()
        .is_none_or(|o| "thesis vote".contains(o.as_str()))
    {
        rows.push(thesis_vote_row(&args, &frames, &crops)?);
    }
    for (name, train) in &candidates {
        if args
            .only
            .as_ref()
            .is_some_and(|o| !name.contains(o.as_str()))
        {
            continue;
        }
        let t = Instant::now();
        let clf = train()?;
        let train_s = t.elapsed().as_secs_f64();
        let mut sva = vec![0f32; yva.len()];
        clf.score_all(&xva, DIM, &mut sva);
        let op = operating_point::choose(&sva, &yva, args.target, "validation")?;
        let mut ste = vec![0f32; yte.len()];
        clf.score_all(&xte, DIM, &mut ste);
        let test = metrics_at(&ste, &yte, op.threshold);
        // Post-filter: neighbours must score above the level that only 5 % of validation
        // obstacles reach; own score above the level 50 % of validation obstacles reach.
        let obstacle_scores: Vec<f32> = sva
            .iter()
            .zip(&yva)
            .filter(|(_, &g)| !g)
            .map(|(&s, _)| s)
            .collect();
        let pf = PostFilter {
            confident_grass: quantile(&obstacle_scores, 0.95),
            min_own_score: quantile(&obstacle_scores, 0.5),
        };
        let filtered = filtered_metrics(&frames, &clf, op.threshold, &pf);
        if args.per_class {
            per_class_report(&args, &frames, &clf, op.threshold)?;
        }
        let (cost_us, score_us) = measure_cost(&crops, &args, cfg, &clf)?;
        rows.push(Row {
            name: name.to_string(),
            test,
            test_auc: roc_auc(&ste, &yte),
            val: op.metrics,
            threshold: op.threshold,
            filtered: Some(filtered),
            cost_us,
            score_us,
            train_s,
        });
    }
    let trees = grassd::vision::classifier::ClassifierKind::Trees;
    let default = trees.default_features();
    let only = |name: &str| args.only.as_ref().is_none_or(|o| name.contains(o.as_str()));
    if only("kfold") {
        // Without and with the neighbour spread `grassd train` gives the trees.
        for spread in [NeighbourSpread::default(), trees.default_spread()] {
            rows.push(kfold_row(&args, &frames, &own, cfg, &crops, spread, false)?);
        }
        // What `grassd train` builds: own features + the coarse patch, with the spread.
        for spread in [NeighbourSpread::default(), trees.default_spread()] {
            rows.push(kfold_row(
                &args, &frames, &default, cfg, &crops, spread, false,
            )?);
        }
    }
    if only("kfold envelope") {
        // What `grassd train` ships: the same with the grass envelope, fitted per fold.
        let spread = trees.default_spread();
        rows.push(kfold_row(
            &args, &frames, &default, cfg, &crops, spread, true,
        )?);
    }
    if args
        .only
        .as_ref()
        .is_some_and(|o| "network".contains(o.as_str()))
    {
        rows.extend(network_rows(&args, &frames, cfg, &crops)?);
    }
    print_table(&rows, args.target);
    if let Some(path) = &args.json {
        write_json(path, &args, &rows)?;
    }
    Ok(())
}

/// The grass envelope `grassd train` fits on the grass rows among `x` (DIM-wide).
fn envelope_of(x: &[f32], y: &[bool]) -> anyhow::Result<Checker> {
    let mut set = BlockSet::default();
    let rows: Vec<f32> = x
        .chunks_exact(DIM)
        .flat_map(|r| r[..NUM_FEATURES].iter().copied())
        .collect();
    set.add_frame(&rows, y.len(), 1, y.iter().map(|&g| Some(g)));
    GrassEnvelope::fit(&set)
        .context("no grass to fit an envelope on")?
        .checker()
        .map_err(anyhow::Error::msg)
}

/// Trees on train + validation frames; the threshold from 3-fold out-of-fold scores over those
/// frames (folds by frame group), applied to the model trained on all of them; test as usual.
/// With `envelope`, each fold's scores (and the test frames') are vetoed by the grass envelope
/// of the frames that fold's trees were trained on, as `grassd train` does.
fn kfold_row(
    args: &Args,
    frames: &[FrameBlocks],
    own: &[usize],
    cfg: FeatureConfig,
    crops: &[RgbImage],
    spread: NeighbourSpread,
    envelope: bool,
) -> anyhow::Result<Row> {
    let t0 = Instant::now();
    // The folds `grassd train` uses (frame numbers within 20 share a fold).
    let fold_of = |f: &FrameBlocks| grassd::vision::classifier::fold_of(&f.id, 3);
    let pool: Vec<&FrameBlocks> = frames.iter().filter(|f| f.part != Part::Test).collect();
    let rows_of = |sel: &dyn Fn(&FrameBlocks) -> bool| labelled_rows(&pool, sel);
    let (mut oof_s, mut oof_y) = (Vec::new(), Vec::new());
    for k in 0..3 {
        let (x, y) = rows_of(&|f| fold_of(f) != k);
        let clf = Classifier::Trees(Trees::train(
            &Samples::new(&x, DIM, &y)?,
            own,
            TreeParams::default(),
        )?);
        let veto = envelope.then(|| envelope_of(&x, &y)).transpose()?;
        for f in pool.iter().filter(|f| fold_of(f) == k) {
            let (sv, yv) = spread_scores(&clf, f, spread, veto.as_ref());
            oof_s.extend(sv);
            oof_y.extend(yv);
        }
    }
    let op = operating_point::choose(&oof_s, &oof_y, args.target, "3-fold out-of-fold")?;
    let (x, y) = rows_of(&|_| true);
    let clf = Classifier::Trees(Trees::train(
        &Samples::new(&x, DIM, &y)?,
        own,
        TreeParams::default(),
    )?);
    let veto = envelope.then(|| envelope_of(&x, &y)).transpose()?;
    let (mut ste, mut yte) = (Vec::new(), Vec::new());
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        let (sv, yv) = spread_scores(&clf, f, spread, veto.as_ref());
        ste.extend(sv);
        yte.extend(yv);
    }
    let (cost_us, score_us) = measure_cost(crops, args, cfg, &clf)?;
    let set = if own.iter().any(|&f| f >= FIRST_PATCH_FEATURE) {
        "own-block + coarse patch"
    } else {
        "own-block"
    };
    Ok(Row {
        name: if spread.weight > 0.0 {
            format!(
                "trees {set}, train+val, 3-fold threshold, neighbour spread {}{}",
                spread.weight,
                if envelope { ", grass envelope" } else { "" }
            )
        } else {
            format!("trees {set}, train+val, 3-fold threshold")
        },
        test: metrics_at(&ste, &yte, op.threshold),
        test_auc: roc_auc(&ste, &yte),
        val: op.metrics,
        threshold: op.threshold,
        filtered: None,
        cost_us,
        score_us,
        train_s: t0.elapsed().as_secs_f64(),
    })
}

/// The network of `vision::net` alone and averaged with the default trees, by the default
/// protocol (`kfold_row`): nets trained on the 3 folds' complements give out-of-fold block
/// logits for the threshold, a net trained on every train + validation frame scores the test
/// frames. A block's network score is its logit map sampled at the block centre. Averaged:
/// `(1 - a) * trees + a * network` per block, then the trees' neighbour spread.
fn network_rows(
    args: &Args,
    frames: &[FrameBlocks],
    cfg: FeatureConfig,
    crops: &[RgbImage],
) -> anyhow::Result<Vec<Row>> {
    let t0 = Instant::now();
    let kind = grassd::vision::classifier::ClassifierKind::Trees;
    let (features, spread) = (kind.default_features(), kind.default_spread());
    let fold_of = |f: &FrameBlocks| grassd::vision::classifier::fold_of(&f.id, 3);
    let pool: Vec<&FrameBlocks> = frames.iter().filter(|f| f.part != Part::Test).collect();
    let params = NetParams {
        epochs: args.net_epochs,
        seed: args.net_seed,
        ..NetParams::default()
    };
    // Jobs 0..3 leave fold k out; job 3 sees every pool frame. Two at a time (one per core).
    let train_net = |job: usize| -> (Net, Vec<f64>) {
        let examples: Vec<&Example> = pool
            .iter()
            .filter(|f| job == 3 || fold_of(f) != job)
            .map(|f| &f.net)
            .collect();
        let mut t = Trainer::new(Net::init(args.net_seed * 100 + job as u64));
        let losses = t.train(
            &examples,
            &NetParams {
                seed: params.seed * 100 + job as u64,
                ..params
            },
        );
        (t.net, losses)
    };
    let nets: Vec<(Net, Vec<f64>)> = std::thread::scope(|s| {
        let mut out = Vec::new();
        for pair in [[0, 1], [2, 3]] {
            let handles = pair.map(|j| s.spawn(move || train_net(j)));
            for h in handles {
                out.push(h.join().expect("training thread"));
            }
        }
        out
    });
    for (j, (_, l)) in nets.iter().enumerate() {
        eprintln!(
            "network job {j}: loss {:.4} after epoch 1, {:.4} after epoch {}",
            l.first().unwrap_or(&f64::NAN),
            l.last().unwrap_or(&f64::NAN),
            l.len()
        );
    }
    let logits_of = |n: &Net, f: &FrameBlocks| -> Vec<f32> {
        let map = n.forward(&f.net.input);
        let c = args.block / 2;
        (0..f.rows * f.cols)
            .map(|i| {
                let (r, col) = (i / f.cols, i % f.cols);
                net::sample_at(
                    &map,
                    &f.net.input,
                    col * args.stride + c,
                    r * args.stride + c,
                )
            })
            .collect()
    };
    let mut out_rows = Vec::new();
    for blend in [1.0f32, args.net_blend] {
        let (mut oof_s, mut oof_y) = (Vec::new(), Vec::new());
        let (mut ste, mut yte) = (Vec::new(), Vec::new());
        let score =
            |f: &FrameBlocks, n: &Net, trees: Option<&Classifier>| -> (Vec<f32>, Vec<bool>) {
                let net_logit = logits_of(n, f);
                let cells = f.cols * f.rows;
                let mut raw = vec![0f32; cells];
                if let Some(t) = trees {
                    t.score_all(&f.features, DIM, &mut raw);
                }
                for (r, z) in raw.iter_mut().zip(&net_logit) {
                    *r = (1.0 - blend) * *r + blend * z;
                }
                let mut spread_out = vec![0f32; cells];
                spread.apply(f.cols, f.rows, &raw, &mut spread_out);
                f.labels
                    .iter()
                    .zip(spread_out)
                    .filter_map(|(l, s)| l.map(|g| (s, g)))
                    .unzip()
            };
        let train_trees = |sel: &dyn Fn(&FrameBlocks) -> bool| -> anyhow::Result<Classifier> {
            let (x, y) = labelled_rows(&pool, sel);
            Ok(Classifier::Trees(Trees::train(
                &Samples::new(&x, DIM, &y)?,
                &features,
                TreeParams::default(),
            )?))
        };
        for (k, (fold_net, _)) in nets.iter().take(3).enumerate() {
            let trees = if blend < 1.0 {
                Some(train_trees(&|f| fold_of(f) != k)?)
            } else {
                None
            };
            for f in pool.iter().filter(|f| fold_of(f) == k) {
                let (sv, yv) = score(f, fold_net, trees.as_ref());
                oof_s.extend(sv);
                oof_y.extend(yv);
            }
        }
        let op = operating_point::choose(&oof_s, &oof_y, args.target, "3-fold out-of-fold")?;
        let trees = if blend < 1.0 {
            Some(train_trees(&|_| true)?)
        } else {
            None
        };
        for f in frames.iter().filter(|f| f.part == Part::Test) {
            let (sv, yv) = score(f, &nets[3].0, trees.as_ref());
            ste.extend(sv);
            yte.extend(yv);
        }
        let (cost_us, score_us) = match &trees {
            Some(t) => measure_cost(crops, args, cfg, t)?,
            None => (f64::NAN, f64::NAN),
        };
        out_rows.push(Row {
            name: if blend < 1.0 {
                format!(
                    "{:.2} x trees own-block + coarse patch + {blend:.2} x network ({} epochs, seed {}), 3-fold threshold, spread {}",
                    1.0 - blend,
                    params.epochs,
                    params.seed,
                    spread.weight
                )
            } else {
                format!(
                    "network alone ({} epochs, seed {}), 3-fold threshold, spread {}",
                    params.epochs, params.seed, spread.weight
                )
            },
            test: metrics_at(&ste, &yte, op.threshold),
            test_auc: roc_auc(&ste, &yte),
            val: op.metrics,
            threshold: op.threshold,
            filtered: None,
            cost_us,
            score_us,
            train_s: t0.elapsed().as_secs_f64(),
        });
    }
    Ok(out_rows)
}

/// Feature rows and labels of the labelled blocks of the frames of `pool` that `sel` picks.
fn labelled_rows(
    pool: &[&FrameBlocks],
    sel: &dyn Fn(&FrameBlocks) -> bool,
) -> (Vec<f32>, Vec<bool>) {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for f in pool.iter().filter(|f| sel(f)) {
        for (i, l) in f.labels.iter().enumerate() {
            if let Some(g) = l {
                x.extend_from_slice(&f.features[i * DIM..(i + 1) * DIM]);
                y.push(*g);
            }
        }
    }
    (x, y)
}

/// Scores of a frame's labelled cells as the pipeline computes them (every cell scored, then
/// spread over neighbours, then the grass envelope's veto if given), with their labels.
fn spread_scores(
    clf: &Classifier,
    f: &FrameBlocks,
    spread: NeighbourSpread,
    envelope: Option<&Checker>,
) -> (Vec<f32>, Vec<bool>) {
    let cells = f.cols * f.rows;
    let mut raw = vec![0f32; cells];
    clf.score_all(&f.features, DIM, &mut raw);
    let mut out = vec![0f32; cells];
    spread.apply(f.cols, f.rows, &raw, &mut out);
    if let Some(c) = envelope {
        c.veto(&f.features, DIM, &mut out);
    }
    f.labels
        .iter()
        .zip(out)
        .filter_map(|(l, s)| l.map(|g| (s, g)))
        .unzip()
}

fn quantile(v: &[f32], q: f64) -> f32 {
    if v.is_empty() {
        return f32::INFINITY;
    }
    let mut s = v.to_vec();
    s.sort_by(f32::total_cmp);
    s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

/// Test figures after the neighbourhood post-filter (applied on each test frame's full grid).
fn filtered_metrics(
    frames: &[FrameBlocks],
    clf: &Classifier,
    threshold: f32,
    pf: &PostFilter,
) -> Metrics {
    let (mut pred_all, mut lab_all) = (Vec::new(), Vec::new());
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        let n = f.cols * f.rows;
        let mut scores = vec![0f32; n];
        clf.score_all(&f.features, DIM, &mut scores);
        let grass: Vec<bool> = scores.iter().map(|&s| s >= threshold).collect();
        let mut out = vec![false; n];
        pf.apply(f.cols, f.rows, &scores, &grass, &mut out);
        for (i, l) in f.labels.iter().enumerate() {
            if let Some(g) = l {
                pred_all.push(out[i]);
                lab_all.push(*g);
            }
        }
    }
    Metrics::from_decisions(&pred_all, &lab_all)
}

/// Share of test blocks called grass, by the block's majority YCOR class (labels.png).
fn per_class_report(
    args: &Args,
    frames: &[FrameBlocks],
    clf: &Classifier,
    threshold: f32,
) -> anyhow::Result<()> {
    const NAMES: [&str; 9] = [
        "void",
        "smooth trail",
        "grass",
        "rough trail",
        "puddle",
        "obstacle",
        "low veg",
        "high veg",
        "sky",
    ];
    let mut called = [0usize; 9];
    let mut total = [0usize; 9];
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        // labels.png is a palette image; `image` expands it to RGB, so map the palette back.
        const PALETTE: [[u8; 3]; 9] = [
            [255, 255, 255],
            [178, 176, 153],
            [128, 255, 0],
            [156, 76, 30],
            [255, 0, 128],
            [255, 0, 0],
            [0, 160, 0],
            [40, 80, 0],
            [1, 88, 255],
        ];
        let rgb = load_rgb(&args.data.join("train").join(&f.id).join("labels.png"))?;
        let lab = grassd::frame::GrayImage {
            width: rgb.width,
            height: rgb.height,
            data: rgb
                .data
                .chunks_exact(3)
                .map(|p| PALETTE.iter().position(|q| q == p).unwrap_or(0) as u8)
                .collect(),
        };
        let mut scores = vec![0f32; f.cols * f.rows];
        clf.score_all(&f.features, DIM, &mut scores);
        for r in 0..f.rows {
            for c in 0..f.cols {
                let i = r * f.cols + c;
                if f.labels[i].is_none() {
                    continue;
                }
                let mut hist = [0usize; 9];
                for y in r * args.stride..r * args.stride + args.block {
                    for x in c * args.stride..c * args.stride + args.block {
                        let v = lab.data[y * lab.width + x] as usize;
                        if v < 9 {
                            hist[v] += 1;
                        }
                    }
                }
                let k = (1..9).max_by_key(|&k| hist[k]).unwrap_or(0);
                total[k] += 1;
                called[k] += (scores[i] >= threshold) as usize;
            }
        }
    }
    let mut band = [[0usize; 4]; 6]; // [grass total, grass called, obst total, obst called]
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        let mut scores = vec![0f32; f.cols * f.rows];
        clf.score_all(&f.features, DIM, &mut scores);
        for (i, l) in f.labels.iter().enumerate() {
            if let Some(g) = l {
                let b = (i / f.cols) * 6 / f.rows;
                let k = if *g { 0 } else { 2 };
                band[b][k] += 1;
                band[b][k + 1] += (scores[i] >= threshold) as usize;
            }
        }
    }
    for (b, v) in band.iter().enumerate() {
        println!(
            "#   row band {b}/6: grass {:>5} recall {:5.1} %, obstacles {:>5} passed {:5.1} %",
            v[0],
            100.0 * v[1] as f64 / v[0].max(1) as f64,
            v[2],
            100.0 * v[3] as f64 / v[2].max(1) as f64
        );
    }
    for k in 1..9 {
        if total[k] > 0 {
            println!(
                "#   {:>12}: {:>6} blocks, {:5.1} % called grass",
                NAMES[k],
                total[k],
                100.0 * called[k] as f64 / total[k] as f64
            );
        }
    }
    Ok(())
}

fn cost_crops(args: &Args, frames: &[FrameBlocks]) -> anyhow::Result<Vec<RgbImage>> {
    let mut crops = Vec::new();
    for f in frames.iter().filter(|f| f.part == Part::Test).take(12) {
        let img = load_rgb(&args.data.join("train").join(&f.id).join("rgb.jpg"))?;
        let (cw, ch) = (640.min(img.width), 480.min(img.height));
        let (x0, y0) = ((img.width - cw) / 2, img.height - ch);
        let mut c = RgbImage::new(cw, ch);
        for y in 0..ch {
            let src =
                &img.data[((y0 + y) * img.width + x0) * 3..((y0 + y) * img.width + x0 + cw) * 3];
            c.data[y * cw * 3..(y + 1) * cw * 3].copy_from_slice(src);
        }
        crops.push(c);
    }
    Ok(crops)
}

/// Median µs per frame of features + scoring on the crops (scaled to 640x480 pixels if the
/// dataset frames are smaller).
/// (total, scoring only) median µs per 640x480 frame.
fn measure_cost(
    crops: &[RgbImage],
    args: &Args,
    cfg: FeatureConfig,
    clf: &Classifier,
) -> anyhow::Result<(f64, f64)> {
    let Some(first) = crops.first() else {
        return Ok((f64::NAN, f64::NAN));
    };
    let mut maker = RowMaker::new(first.width, first.height, args, cfg)?;
    let thesis = clf
        .features()
        .iter()
        .any(|&f| (NUM_FEATURES..PROTO_AT).contains(&f));
    let cells = maker.fx.layout().cells();
    let mut rows = vec![0f32; cells * DIM];
    let mut scores = vec![0f32; cells];
    let mut grass = vec![false; cells];
    let mut times = Vec::new();
    let mut score_times = Vec::new();
    for _rep in 0..3 {
        for c in crops {
            let t = thread_cpu_us();
            maker.rows(c, thesis, &mut rows)?;
            let t1 = thread_cpu_us();
            clf.score_all(&rows, DIM, &mut scores);
            for (g, s) in grass.iter_mut().zip(&scores) {
                *g = *s >= 0.0;
            }
            let t2 = thread_cpu_us();
            times.push(t2 - t);
            score_times.push(t2 - t1);
            std::hint::black_box(&grass);
        }
    }
    times.sort_by(f64::total_cmp);
    score_times.sort_by(f64::total_cmp);
    let scale = (640.0 * 480.0) / (first.width * first.height) as f64;
    Ok((
        times[times.len() / 2] * scale,
        score_times[score_times.len() / 2] * scale,
    ))
}

/// The thesis vote, trained by `vision`'s own protocol on the same split: grass statistics from
/// the training frames, α (eq. 14) from the validation frames; the vote is the score.
fn thesis_vote_row(args: &Args, frames: &[FrameBlocks], crops: &[RgbImage]) -> anyhow::Result<Row> {
    let t0 = Instant::now();
    let mut base = Model::thesis_default();
    base.block = args.block;
    base.stride = args.stride;
    let first = &frames[0];
    let grid = BlockGrid::new(first.mask.width, first.mask.height, args.block, args.stride)?;
    let mut gs = thesis_train::GrassStats::default();
    for f in frames.iter().filter(|f| f.part == Part::Train) {
        let img = load_rgb(&args.data.join("train").join(&f.id).join("rgb.jpg"))?;
        gs.add_frame(&base, &img, &grid, &f.thesis, &Truth::Mask(f.mask.clone()));
    }
    let trained = gs.apply(&base).map_err(anyhow::Error::msg)?;
    let unweighted = thesis_train::unweighted(&trained);
    let mut alpha = thesis_train::AlphaStats::default();
    for f in frames.iter().filter(|f| f.part == Part::Validation) {
        alpha.add_frame(&unweighted, &grid, &f.thesis, &Truth::Mask(f.mask.clone()));
    }
    let mut model = trained.clone();
    if let Some((w, _)) =
        thesis_train::normalised_weights(&alpha.alphas(), &alpha.better_than_chance(), 0.75)
    {
        model.weights = grassd::vision::model::Weights::from_array(w);
    }
    let weights = model.weight_array();
    let n = args.block * args.block;
    let scores_of = |part: Part| -> (Vec<f32>, Vec<bool>) {
        let (mut s, mut y) = (Vec::new(), Vec::new());
        for f in frames.iter().filter(|f| f.part == part) {
            for (i, l) in f.labels.iter().enumerate() {
                if let Some(g) = l {
                    s.push(thesis_stats::classify(&model, &weights, &f.thesis[i], n).0);
                    y.push(*g);
                }
            }
        }
        (s, y)
    };
    let (sva, yva) = scores_of(Part::Validation);
    let (ste, yte) = scores_of(Part::Test);
    let op = operating_point::choose(&sva, &yva, args.target, "validation")?;
    let at_half = metrics_at(&ste, &yte, 0.5 + 1e-6);
    println!(
        "# thesis vote at its own 0.5 threshold on test: grass recall {:.3}, obstacle recall {:.3}",
        at_half.grass_recall, at_half.obstacle_recall
    );
    let train_s = t0.elapsed().as_secs_f64();
    // Cost: the whole thesis Segmenter (stats + vote + mask) per 640x480 crop.
    let mut seg = Segmenter::new(&model, crops[0].width, crops[0].height)?;
    let mut out = grassd::vision::Segmentation::new(seg.grid());
    let mut times = Vec::new();
    for _ in 0..3 {
        for c in crops {
            let t = thread_cpu_us();
            seg.segment(c.view(), &mut out)?;
            times.push(thread_cpu_us() - t);
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(Row {
        name: "thesis vote (trained)".into(),
        test: metrics_at(&ste, &yte, op.threshold),
        test_auc: roc_auc(&ste, &yte),
        val: op.metrics,
        threshold: op.threshold,
        filtered: None,
        cost_us: times[times.len() / 2],
        score_us: f64::NAN,
        train_s,
    })
}

/// The whole vision step as the daemon runs it (`Segmenter::segment`: features, scores,
/// threshold, post-filter, votes) on the six 640x480 replay fixtures, one thread, 3000 frames
/// after 60 warm-up frames.
fn bench_model(path: &Path) -> anyhow::Result<()> {
    let model = Model::load(path)?;
    let mut imgs = Vec::new();
    for i in 0..6 {
        imgs.push(load_rgb(Path::new(&format!(
            "fixtures/replay/weed{i:02}.jpg"
        )))?);
    }
    let (w, h) = (imgs[0].width, imgs[0].height);
    let mut seg = Segmenter::new(&model, w, h)?;
    let mut out = grassd::vision::Segmentation::new(seg.grid());
    for k in 0..60 {
        seg.segment(imgs[k % 6].view(), &mut out)?;
    }
    let mut cpu = Vec::new();
    let wall0 = Instant::now();
    for k in 0..3000 {
        let t = thread_cpu_us();
        seg.segment(imgs[k % 6].view(), &mut out)?;
        cpu.push(thread_cpu_us() - t);
    }
    let wall = wall0.elapsed().as_secs_f64() * 1e6 / 3000.0;
    cpu.sort_by(f64::total_cmp);
    let kind = model
        .classifier
        .as_ref()
        .map(|c| c.classifier.kind())
        .unwrap_or("thesis vote");
    println!(
        "{}: {} on {w}x{h}, {} cells: thread CPU per frame median {:.0} µs, p10 {:.0} µs, p90 {:.0} µs; wall mean {:.0} µs",
        path.display(),
        kind,
        seg.grid().len(),
        cpu[cpu.len() / 2],
        cpu[cpu.len() / 10],
        cpu[cpu.len() * 9 / 10],
        wall
    );
    Ok(())
}

/// This thread's CPU time in µs: the machine is shared, so wall time would count other
/// processes' time slices.
fn thread_cpu_us() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes into it.
    #[allow(unsafe_code)]
    unsafe {
        libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts);
    }
    ts.tv_sec as f64 * 1e6 + ts.tv_nsec as f64 / 1e3
}

fn print_table(rows: &[Row], target: f64) {
    println!(
        "\n## test split, threshold chosen on validation for grass recall >= {:.2}",
        target
    );
    println!(
        "| classifier | grass recall | obstacle recall | balanced acc | grass IoU | AUC | +postfilter grass/obst recall | val grass/obst recall | µs/frame 640x480 (of which scoring) | train s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let pf = r
            .filtered
            .map(|m| format!("{:.3} / {:.3}", m.grass_recall, m.obstacle_recall))
            .unwrap_or_default();
        println!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.3} / {:.3} | {:.0} ({:.0}) | {:.1} |",
            r.name,
            r.test.grass_recall,
            r.test.obstacle_recall,
            r.test.balanced_accuracy,
            r.test.grass_iou,
            r.test_auc,
            pf,
            r.val.grass_recall,
            r.val.obstacle_recall,
            r.cost_us,
            r.score_us,
            r.train_s
        );
    }
}

fn write_json(path: &Path, args: &Args, rows: &[Row]) -> anyhow::Result<()> {
    let v: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            serde_json::json!({
                "classifier": r.name, "threshold": r.threshold, "test": r.test, "test_auc": r.test_auc,
                "validation": r.val, "postfiltered_test": r.filtered, "cost_us_640x480": r.cost_us, "scoring_us_640x480": r.score_us,
            })
        })
        .collect();
    let doc = serde_json::json!({
        "data": args.data, "block": args.block, "stride": args.stride, "target": args.target,
        "subsample": args.subsample, "rows": v,
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Prototype features (issue 7 follow-up): computed here, naively, to measure candidate feature
// groups by grouped cross-validation before building them into `vision::features`.

/// Names of the prototype features appended to every block row.
const PROTO_NAMES: [&str; PROTO_N] = [
    "p_cedge2",
    "p_cedge4",
    "p_cedge8",
    "p_ccv2",
    "p_ccv4",
    "p_ccv8",
    "p_ori2_h",
    "p_ori2_v",
    "p_ori2_d1",
    "p_ori2_d2",
    "p_ori4_h",
    "p_ori4_v",
    "p_ori4_d1",
    "p_ori4_d2",
    "p_dark_frame",
    "p_dark_block",
    "p_bright_block",
    "p_ih0",
    "p_ih1",
    "p_ih2",
    "p_ih3",
    "p_ih4",
    "p_exg0",
    "p_exg1",
    "p_exg2",
    "p_exg3",
    "p_ch00",
    "p_ch01",
    "p_ch02",
    "p_ch10",
    "p_ch11",
    "p_ch12",
    "p_ch20",
    "p_ch21",
    "p_ch22",
    "p_col",
];
const PROTO_N: usize = 36;
const PROTO_AT: usize = NUM_FEATURES + THESIS_NAMES.len();

/// Prototype features of every cell of layout (block, stride) over `img` into `out`
/// (cells x PROTO_N).
fn proto_features(img: &RgbImage, block: usize, stride: usize, out: &mut [f32]) {
    let (w, h) = (img.width, img.height);
    let cols = (w - block) / stride + 1;
    let rows = (h - block) / stride + 1;
    let s: Vec<i32> = img
        .data
        .chunks_exact(3)
        .map(|p| p[0] as i32 + p[1] as i32 + p[2] as i32)
        .collect();
    let (cw, ch) = ((cols - 1) * stride + block, (rows - 1) * stride + block);
    let mut fsum = 0f64;
    let mut fn_ = 0f64;
    for y in (0..ch).step_by(2) {
        for x in (0..cw).step_by(2) {
            fsum += s[y * w + x] as f64;
            fn_ += 1.0;
        }
    }
    let fmean = (fsum / fn_).max(1.0);
    // Box-downsampled S at k = 2, 4, 8.
    let down = |k: usize| -> (Vec<f32>, usize, usize) {
        let (dw, dh) = (w / k, h / k);
        let mut d = vec![0f32; dw * dh];
        for cy in 0..dh {
            for cx in 0..dw {
                let mut a = 0i64;
                for y in cy * k..cy * k + k {
                    for x in cx * k..cx * k + k {
                        a += s[y * w + x] as i64;
                    }
                }
                d[cy * dw + cx] = a as f32 / (k * k) as f32;
            }
        }
        (d, dw, dh)
    };
    let ds = [down(2), down(4), down(8)];
    for r in 0..rows {
        for c in 0..cols {
            let (x0, y0) = (c * stride, r * stride);
            let o = &mut out[(r * cols + c) * PROTO_N..][..PROTO_N];
            o.fill(0.0);
            // Pixel level (every second pixel).
            let mut bsum = 0f64;
            let mut bn = 0f64;
            for y in (y0..y0 + block).step_by(2) {
                for x in (x0..x0 + block).step_by(2) {
                    bsum += s[y * w + x] as f64;
                    bn += 1.0;
                }
            }
            let bmean = (bsum / bn).max(1.0);
            for y in (y0..y0 + block).step_by(2) {
                for x in (x0..x0 + block).step_by(2) {
                    let i = y * w + x;
                    let v = s[i] as f64;
                    o[14] += (v < 0.5 * fmean) as u8 as f32;
                    o[15] += (v < 0.6 * bmean) as u8 as f32;
                    o[16] += (v > 1.5 * bmean) as u8 as f32;
                    let q = v / fmean;
                    let ih = if q < 0.5 {
                        0
                    } else if q < 0.8 {
                        1
                    } else if q < 1.25 {
                        2
                    } else if q < 2.0 {
                        3
                    } else {
                        4
                    };
                    o[17 + ih] += 1.0;
                    let (pr, pg, pb) = (
                        img.data[i * 3] as f64,
                        img.data[i * 3 + 1] as f64,
                        img.data[i * 3 + 2] as f64,
                    );
                    let sum = (pr + pg + pb).max(1.0);
                    let e = (2.0 * pg - pr - pb) / sum;
                    let eb = if e < 0.0 {
                        0
                    } else if e < 0.05 {
                        1
                    } else if e < 0.15 {
                        2
                    } else {
                        3
                    };
                    o[22 + eb] += 1.0;
                    let (cr, cg) = (pr / sum, pg / sum);
                    let rb = if cr < 0.28 {
                        0
                    } else if cr < 0.34 {
                        1
                    } else {
                        2
                    };
                    let gb = if cg < 0.36 {
                        0
                    } else if cg < 0.42 {
                        1
                    } else {
                        2
                    };
                    o[26 + rb * 3 + gb] += 1.0;
                }
            }
            for v in &mut o[14..35] {
                *v /= bn as f32;
            }
            o[35] = (x0 as f32 + block as f32 / 2.0) / w as f32;
            // Coarse scales.
            for (si, (d, dw, dh)) in ds.iter().enumerate() {
                let k = [2usize, 4, 8][si];
                let (mut mag, mut m1, mut m2, mut n) = (0f64, 0f64, 0f64, 0f64);
                let mut ori = [0f64; 4];
                let cx0 = (x0 + k - 1 - k / 2).div_ceil(k).max(1);
                let cy0 = (y0 + k - 1 - k / 2).div_ceil(k).max(1);
                for cy in cy0..dh - 1 {
                    if cy * k + k / 2 >= y0 + block {
                        break;
                    }
                    for cx in cx0..dw - 1 {
                        if cx * k + k / 2 >= x0 + block {
                            break;
                        }
                        let v = d[cy * dw + cx] as f64;
                        let gx = (d[cy * dw + cx + 1] - d[cy * dw + cx - 1]) as f64;
                        let gy = (d[(cy + 1) * dw + cx] - d[(cy - 1) * dw + cx]) as f64;
                        let m = gx.abs() + gy.abs();
                        mag += m;
                        m1 += v;
                        m2 += v * v;
                        n += 1.0;
                        let b = if gx.abs() > 2.0 * gy.abs() {
                            0
                        } else if gy.abs() > 2.0 * gx.abs() {
                            1
                        } else if gx * gy > 0.0 {
                            2
                        } else {
                            3
                        };
                        ori[b] += m;
                    }
                }
                let n = n.max(1.0);
                o[si] = (mag / n / bmean) as f32;
                let mm = m1 / n;
                o[3 + si] = ((m2 / n - mm * mm).max(0.0).sqrt() / bmean) as f32;
                if si < 2 {
                    let tot = ori.iter().sum::<f64>().max(1e-9);
                    for b in 0..4 {
                        o[6 + si * 4 + b] = (ori[b] / tot) as f32;
                    }
                }
            }
        }
    }
}

/// Grouped k-fold over frames: the fold of a frame from its id's group (id / 20).
fn cv_fold(id: &str, k: usize) -> usize {
    let n: u64 = id
        .trim_start_matches("iid")
        .parse()
        .unwrap_or_else(|_| fnv1a(id.as_bytes()));
    ((fnv1a(&(n / 20).to_le_bytes()) >> 11) % k as u64) as usize
}

/// Out-of-fold scores of one fold: (pool frame index, score per cell).
type FoldScores = Vec<(usize, Vec<f32>)>;

/// One grouped-CV configuration: which columns, which tree parameters, optional stacking.
struct CvConfig {
    name: String,
    features: Vec<usize>,
    params: TreeParams,
    stack: bool,
    /// Neighbour spread weight applied to every frame's out-of-fold scores (0 = off).
    spread: f32,
}

/// Grouped k-fold CV over the non-test frames: pooled out-of-fold scores -> AUC and obstacle
/// recall at the target grass recall (threshold read off the pooled out-of-fold scores), and
/// the spread of the per-fold obstacle recall at that threshold.
fn run_cv(args: &Args, frames: &[FrameBlocks], cfgs: &[CvConfig]) -> anyhow::Result<()> {
    let k = args.cv_folds;
    let pool: Vec<&FrameBlocks> = frames.iter().filter(|f| f.part != Part::Test).collect();
    let fold: Vec<usize> = pool.iter().map(|f| cv_fold(&f.id, k)).collect();
    println!(
        "# grouped {k}-fold CV over {} train+validation frames (fold sizes {:?})",
        pool.len(),
        (0..k)
            .map(|j| fold.iter().filter(|&&f| f == j).count())
            .collect::<Vec<_>>()
    );
    let rows_of = |sel: &dyn Fn(usize) -> bool| -> (Vec<f32>, Vec<bool>) {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (fi, f) in pool.iter().enumerate() {
            if !sel(fi) {
                continue;
            }
            for (i, l) in f.labels.iter().enumerate() {
                if let Some(g) = l {
                    x.extend_from_slice(&f.features[i * DIM..(i + 1) * DIM]);
                    y.push(*g);
                }
            }
        }
        (x, y)
    };
    println!("| config | OOF AUC | OOF obstacle recall @ grass {:.2} | per-fold obstacle recall (min..max) | per-fold grass recall (min..max) | s |", args.target);
    println!("|---|---|---|---|---|---|");
    for c in cfgs {
        if args
            .only
            .as_ref()
            .is_some_and(|o| !o.split(',').any(|n| n == c.name))
        {
            continue;
        }
        let t0 = Instant::now();
        // Per-frame out-of-fold scores (cells of each pool frame).
        let mut frame_scores: Vec<Vec<f32>> =
            pool.iter().map(|f| vec![0f32; f.cols * f.rows]).collect();
        let results: Vec<anyhow::Result<FoldScores>> = std::thread::scope(|sc| {
            let hs: Vec<_> = (0..k)
                .map(|j| {
                    let rows_of = &rows_of;
                    let pool = &pool;
                    let fold = &fold;
                    sc.spawn(move || -> anyhow::Result<FoldScores> {
                        let (x, y) = rows_of(&|fi| fold[fi] != j);
                        let clf = Trees::train(&Samples::new(&x, DIM, &y)?, &c.features, c.params)?;
                        let mut out = Vec::new();
                        for (fi, f) in pool.iter().enumerate() {
                            if fold[fi] == j {
                                let mut s = vec![0f32; f.cols * f.rows];
                                for (i, row) in f.features.chunks_exact(DIM).enumerate() {
                                    s[i] = clf.score(row);
                                }
                                out.push((fi, s));
                            }
                        }
                        Ok(out)
                    })
                })
                .collect();
            hs.into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("fold panicked")))
                })
                .collect()
        });
        for r in results {
            for (fi, s) in r? {
                frame_scores[fi] = s;
            }
        }
        if c.stack {
            // Second stage on the 3x3 neighbourhood of first-stage scores, trained and
            // evaluated by the same folds on the out-of-fold first-stage scores.
            let stack_rows = |fi: usize| -> Vec<f32> {
                let f = pool[fi];
                stack_features(&frame_scores[fi], f.cols, f.rows, &f.features)
            };
            let srows: Vec<Vec<f32>> = (0..pool.len()).map(stack_rows).collect();
            let mut out_scores: Vec<Vec<f32>> = frame_scores.clone();
            for j in 0..k {
                let (mut x, mut y) = (Vec::new(), Vec::new());
                for (fi, f) in pool.iter().enumerate() {
                    if fold[fi] == j {
                        continue;
                    }
                    for (i, l) in f.labels.iter().enumerate() {
                        if let Some(g) = l {
                            x.extend_from_slice(&srows[fi][i * STACK_N..(i + 1) * STACK_N]);
                            y.push(*g);
                        }
                    }
                }
                let p2 = TreeParams {
                    rounds: 40,
                    ..PREVIOUS_TREES
                };
                let st = Trees::train(
                    &Samples::new(&x, STACK_N, &y)?,
                    &(0..STACK_N).collect::<Vec<_>>(),
                    p2,
                )?;
                for fi in 0..pool.len() {
                    if fold[fi] == j {
                        for (i, row) in srows[fi].chunks_exact(STACK_N).enumerate() {
                            out_scores[fi][i] = st.score(row);
                        }
                    }
                }
            }
            frame_scores = out_scores;
        }
        if c.spread > 0.0 {
            let spread = NeighbourSpread { weight: c.spread };
            for (fi, f) in pool.iter().enumerate() {
                let raw = frame_scores[fi].clone();
                spread.apply(f.cols, f.rows, &raw, &mut frame_scores[fi]);
            }
        }
        let (mut s_all, mut y_all, mut f_all, mut q_all) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (fi, f) in pool.iter().enumerate() {
            for (i, l) in f.labels.iter().enumerate() {
                if let Some(g) = l {
                    s_all.push(frame_scores[fi][i]);
                    y_all.push(*g);
                    f_all.push(fold[fi]);
                    q_all.push(f.fractions[i].unwrap_or(0.0));
                }
            }
        }
        let thr = operating_point::threshold_for_grass_recall(&s_all, &y_all, args.target)?;
        let m = metrics_at(&s_all, &y_all, thr);
        let auc = roc_auc(&s_all, &y_all);
        let (mut omin, mut omax, mut gmin, mut gmax) = (1f64, 0f64, 1f64, 0f64);
        for j in 0..k {
            let (s, y): (Vec<f32>, Vec<bool>) = s_all
                .iter()
                .zip(&y_all)
                .zip(&f_all)
                .filter(|(_, &f)| f == j)
                .map(|((s, y), _)| (*s, *y))
                .unzip();
            let mj = metrics_at(&s, &y, thr);
            omin = omin.min(mj.obstacle_recall);
            omax = omax.max(mj.obstacle_recall);
            gmin = gmin.min(mj.grass_recall);
            gmax = gmax.max(mj.grass_recall);
        }
        println!(
            "| {} | {:.3} | {:.3} | {:.3}..{:.3} | {:.3}..{:.3} | {:.0} |",
            c.name,
            auc,
            m.obstacle_recall,
            omin,
            omax,
            gmin,
            gmax,
            t0.elapsed().as_secs_f64()
        );
        // Diagnosis: how much of the error sits in mixed blocks (grass fraction 0.1..0.9)?
        let (mut pass_mixed, mut pass_pure, mut obst_mixed, mut obst_pure) = (0, 0, 0, 0);
        let (mut miss_mixed, mut miss_pure, mut g_mixed, mut g_pure) = (0, 0, 0, 0);
        for ((&sc, &g), &q) in s_all.iter().zip(&y_all).zip(&q_all) {
            let mixed = q > 0.1 && q < 0.9;
            let called = sc >= thr;
            match (g, mixed) {
                (false, true) => {
                    obst_mixed += 1;
                    pass_mixed += called as usize;
                }
                (false, false) => {
                    obst_pure += 1;
                    pass_pure += called as usize;
                }
                (true, true) => {
                    g_mixed += 1;
                    miss_mixed += (!called) as usize;
                }
                (true, false) => {
                    g_pure += 1;
                    miss_pure += (!called) as usize;
                }
            }
        }
        println!(
            "#   obstacles passed: pure {pass_pure}/{obst_pure} ({:.1} %), mixed {pass_mixed}/{obst_mixed} ({:.1} %); grass missed: pure {miss_pure}/{g_pure} ({:.1} %), mixed {miss_mixed}/{g_mixed} ({:.1} %)",
            100.0 * pass_pure as f64 / obst_pure.max(1) as f64,
            100.0 * pass_mixed as f64 / obst_mixed.max(1) as f64,
            100.0 * miss_pure as f64 / g_pure.max(1) as f64,
            100.0 * miss_mixed as f64 / g_mixed.max(1) as f64,
        );
        // Diagnosis: are the grass misses that set the threshold spread over the frames or
        // concentrated in a few (whose "grass" looks unlike the rest)?
        let mut per_frame: Vec<(usize, usize, &str)> = pool
            .iter()
            .enumerate()
            .map(|(fi, f)| {
                let (mut missed, mut grass) = (0, 0);
                for (i, l) in f.labels.iter().enumerate() {
                    if *l == Some(true) {
                        grass += 1;
                        missed += (frame_scores[fi][i] < thr) as usize;
                    }
                }
                (missed, grass, f.id.as_str())
            })
            .collect();
        per_frame.sort_by_key(|p| std::cmp::Reverse(p.0));
        let total_missed: usize = per_frame.iter().map(|p| p.0).sum();
        let (mut acc, mut half) = (0, 0);
        for p in &per_frame {
            if 2 * acc >= total_missed {
                break;
            }
            acc += p.0;
            half += 1;
        }
        let top: Vec<String> = per_frame
            .iter()
            .take(5)
            .map(|(m, g, id)| format!("{id} {m}/{g}"))
            .collect();
        println!(
            "#   grass missed per frame: {half} of {} frames hold half of the {total_missed} missed grass blocks; most: {}",
            pool.len(),
            top.join(", ")
        );
    }
    Ok(())
}

const STACK_N: usize = 8;

/// Second-stage row per cell: own score, mean / min / max of the existing 8-neighbours' scores,
/// the scores above and below (own when at the border), the row, and the own-minus-mean.
fn stack_features(scores: &[f32], cols: usize, rows: usize, feats: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; cols * rows * STACK_N];
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let own = scores[i];
            let (mut sum, mut n, mut mn, mut mx) = (0f32, 0f32, f32::INFINITY, f32::NEG_INFINITY);
            for rr in r.saturating_sub(1)..(r + 2).min(rows) {
                for cc in c.saturating_sub(1)..(c + 2).min(cols) {
                    if (rr, cc) == (r, c) {
                        continue;
                    }
                    let v = scores[rr * cols + cc];
                    sum += v;
                    n += 1.0;
                    mn = mn.min(v);
                    mx = mx.max(v);
                }
            }
            let mean = if n > 0.0 { sum / n } else { own };
            let above = if r > 0 { scores[i - cols] } else { own };
            let below = if r + 1 < rows { scores[i + cols] } else { own };
            let o = &mut out[i * STACK_N..(i + 1) * STACK_N];
            o.copy_from_slice(&[
                own,
                mean,
                mn.min(own),
                mx.max(own),
                above,
                below,
                feats[i * DIM],
                own - mean,
            ]);
        }
    }
    out
}
