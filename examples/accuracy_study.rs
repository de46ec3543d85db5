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
//! ```text
//! cargo run --release --example accuracy_study -- [--data DIR] [--block 31] [--stride 31]
//!     [--target 0.95] [--json OUT.json] [--subsample 1]
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use grassd::frame::{load_gray, load_rgb, RgbImage};
use grassd::vision::classifier::{
    Classifier, GaussianRatio, Logistic, Mahalanobis, Samples, TreeParams, Trees,
};
use grassd::vision::features::{
    FeatureConfig, FeatureExtractor, FEATURE_NAMES, FIRST_CONTEXT_FEATURE, NUM_FEATURES,
};
use grassd::vision::operating_point::{self, metrics_at, roc_auc, Metrics};
use grassd::vision::postfilter::PostFilter;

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
    let n: u64 = frame_id.trim_start_matches("iid").parse().unwrap_or_else(|_| fnv1a(frame_id.as_bytes()));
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
}

fn block_labels(mask: &[u8], width: usize, block: usize, stride: usize, cols: usize, rows: usize) -> Vec<Option<bool>> {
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
            let mixed = std::env::var_os("STUDY_PURE").is_some() && grass * 5 > grass + other && grass * 5 < 4 * (grass + other);
            out.push(if ignored * 2 > block * block || mixed {
                None
            } else {
                Some(grass * 2 >= grass + other)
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
    let mut fx: Option<FeatureExtractor> = None;
    for dir in dirs {
        let id = dir.file_name().unwrap_or_default().to_string_lossy().into_owned();
        let img = load_rgb(&dir.join("rgb.jpg"))?;
        let mask = load_gray(&dir.join("grass_mask.png"))?;
        if (mask.width, mask.height) != (img.width, img.height) {
            bail!("{}: mask size differs from image", dir.display());
        }
        let ex = match &mut fx {
            Some(e) if e.layout().width == img.width && e.layout().height == img.height => e,
            _ => fx.insert(FeatureExtractor::new(img.width, img.height, args.block, args.stride, cfg)?),
        };
        let l = ex.layout();
        let mut features = vec![0f32; ex.output_len()];
        ex.extract(img.view(), &mut features)?;
        let labels = block_labels(&mask.data, img.width, l.block, l.stride, l.cols, l.rows);
        frames.push(FrameBlocks {
            part: part_of(&id),
            id,
            cols: l.cols,
            rows: l.rows,
            features,
            labels,
        });
    }
    Ok(frames)
}

/// Labelled blocks of one part as a flat matrix.
fn gather(frames: &[FrameBlocks], part: Part) -> (Vec<f32>, Vec<bool>) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for f in frames.iter().filter(|f| f.part == part) {
        for (i, l) in f.labels.iter().enumerate() {
            if let Some(g) = l {
                x.extend_from_slice(&f.features[i * NUM_FEATURES..(i + 1) * NUM_FEATURES]);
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
    train_s: f64,
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    let cfg = FeatureConfig {
        subsample: args.subsample,
        ..FeatureConfig::default()
    };
    let t0 = Instant::now();
    let frames = load_frames(&args, cfg)?;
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
    let (xtr, ytr) = gather(&frames, Part::Train);
    let (xva, yva) = gather(&frames, Part::Validation);
    let (xte, yte) = gather(&frames, Part::Test);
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
    let str_ = Samples::new(&xtr, NUM_FEATURES, &ytr)?;

    let all: Vec<usize> = (0..NUM_FEATURES).collect();
    let no_row: Vec<usize> = (1..NUM_FEATURES).collect();
    let own: Vec<usize> = (0..FIRST_CONTEXT_FEATURE).collect();
    let idx = |names: &[&str]| -> Vec<usize> {
        names.iter().map(|n| FEATURE_NAMES.iter().position(|f| f == n).expect("feature name")).collect()
    };
    let colour_basic = idx(&["chroma_r", "chroma_g", "exg", "intensity", "edge_x", "edge_y"]);

    type Trainer<'a> = Box<dyn Fn() -> anyhow::Result<Classifier> + 'a>;
    let candidates: Vec<(&str, Trainer)> = vec![
        ("mahalanobis basic6", Box::new(|| Ok(Classifier::Mahalanobis(Mahalanobis::train(&str_, &colour_basic)?)))),
        ("mahalanobis all", Box::new(|| Ok(Classifier::Mahalanobis(Mahalanobis::train(&str_, &all)?)))),
        ("gauss-ratio all", Box::new(|| Ok(Classifier::GaussianRatio(GaussianRatio::train(&str_, &all)?)))),
        ("logistic all", Box::new(|| Ok(Classifier::Logistic(Logistic::train(&str_, &all, 1.0, true)?)))),
        ("logistic no-row", Box::new(|| Ok(Classifier::Logistic(Logistic::train(&str_, &no_row, 1.0, true)?)))),
        ("logistic own-block", Box::new(|| Ok(Classifier::Logistic(Logistic::train(&str_, &own, 1.0, true)?)))),
        ("trees own-block", Box::new(|| Ok(Classifier::Trees(Trees::train(&str_, &own, TreeParams::default())?)))),
        ("trees all", Box::new(|| Ok(Classifier::Trees(Trees::train(&str_, &all, TreeParams::default())?)))),
        ("trees all d4 r300", Box::new(|| Ok(Classifier::Trees(Trees::train(&str_, &all, TreeParams { depth: 4, rounds: 300, learning_rate: 0.1, ..TreeParams::default() })?)))),
        ("trees no-row", Box::new(|| Ok(Classifier::Trees(Trees::train(&str_, &no_row, TreeParams::default())?)))),
    ];

    // 640x480 crops of the test frames for the cost measurement.
    let crops = cost_crops(&args, &frames)?;
    let mut rows = Vec::new();
    for (name, train) in &candidates {
        if args.only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            continue;
        }
        let t = Instant::now();
        let clf = train()?;
        let train_s = t.elapsed().as_secs_f64();
        let mut sva = vec![0f32; yva.len()];
        clf.score_all(&xva, NUM_FEATURES, &mut sva);
        let op = operating_point::choose(&sva, &yva, args.target, "validation")?;
        let mut ste = vec![0f32; yte.len()];
        clf.score_all(&xte, NUM_FEATURES, &mut ste);
        let test = metrics_at(&ste, &yte, op.threshold);
        // Post-filter: neighbours must score above the level that only 1 % of validation
        // obstacles reach; own score above the level 50 % of validation obstacles reach.
        let obstacle_scores: Vec<f32> = sva.iter().zip(&yva).filter(|(_, &g)| !g).map(|(&s, _)| s).collect();
        let pf = PostFilter {
            confident_grass: quantile(&obstacle_scores, 0.99),
            min_own_score: quantile(&obstacle_scores, 0.5),
        };
        let filtered = filtered_metrics(&frames, &clf, op.threshold, &pf);
        if args.per_class {
            per_class_report(&args, &frames, &clf, op.threshold)?;
        }
        let cost_us = measure_cost(&crops, &args, cfg, &clf)?;
        rows.push(Row {
            name: name.to_string(),
            test,
            test_auc: roc_auc(&ste, &yte),
            val: op.metrics,
            threshold: op.threshold,
            filtered: Some(filtered),
            cost_us,
            train_s,
        });
    }
    print_table(&rows, args.target);
    if let Some(path) = &args.json {
        write_json(path, &args, &rows)?;
    }
    Ok(())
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
fn filtered_metrics(frames: &[FrameBlocks], clf: &Classifier, threshold: f32, pf: &PostFilter) -> Metrics {
    let (mut pred_all, mut lab_all) = (Vec::new(), Vec::new());
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        let n = f.cols * f.rows;
        let mut scores = vec![0f32; n];
        clf.score_all(&f.features, NUM_FEATURES, &mut scores);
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
fn per_class_report(args: &Args, frames: &[FrameBlocks], clf: &Classifier, threshold: f32) -> anyhow::Result<()> {
    const NAMES: [&str; 9] = ["void", "smooth trail", "grass", "rough trail", "puddle", "obstacle", "low veg", "high veg", "sky"];
    let mut called = [0usize; 9];
    let mut total = [0usize; 9];
    for f in frames.iter().filter(|f| f.part == Part::Test) {
        // labels.png is a palette image; `image` expands it to RGB, so map the palette back.
        const PALETTE: [[u8; 3]; 9] = [
            [255, 255, 255], [178, 176, 153], [128, 255, 0], [156, 76, 30], [255, 0, 128],
            [255, 0, 0], [0, 160, 0], [40, 80, 0], [1, 88, 255],
        ];
        let rgb = load_rgb(&args.data.join("train").join(&f.id).join("labels.png"))?;
        let lab = grassd::frame::GrayImage {
            width: rgb.width,
            height: rgb.height,
            data: rgb.data.chunks_exact(3).map(|p| PALETTE.iter().position(|q| q == p).unwrap_or(0) as u8).collect(),
        };
        let mut scores = vec![0f32; f.cols * f.rows];
        clf.score_all(&f.features, NUM_FEATURES, &mut scores);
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
    for k in 1..9 {
        if total[k] > 0 {
            println!("#   {:>12}: {:>6} blocks, {:5.1} % called grass", NAMES[k], total[k], 100.0 * called[k] as f64 / total[k] as f64);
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
            let src = &img.data[((y0 + y) * img.width + x0) * 3..((y0 + y) * img.width + x0 + cw) * 3];
            c.data[y * cw * 3..(y + 1) * cw * 3].copy_from_slice(src);
        }
        crops.push(c);
    }
    Ok(crops)
}

/// Median µs per frame of features + scoring on the crops (scaled to 640x480 pixels if the
/// dataset frames are smaller).
fn measure_cost(crops: &[RgbImage], args: &Args, cfg: FeatureConfig, clf: &Classifier) -> anyhow::Result<f64> {
    let Some(first) = crops.first() else { return Ok(f64::NAN) };
    let mut fx = FeatureExtractor::new(first.width, first.height, args.block, args.stride, cfg)?;
    let mut feats = vec![0f32; fx.output_len()];
    let mut scores = vec![0f32; fx.layout().cells()];
    let mut grass = vec![false; scores.len()];
    let mut times = Vec::new();
    for _rep in 0..3 {
        for c in crops {
            let t = thread_cpu_us();
            fx.extract(c.view(), &mut feats)?;
            clf.score_all(&feats, NUM_FEATURES, &mut scores);
            for (g, s) in grass.iter_mut().zip(&scores) {
                *g = *s >= 0.0;
            }
            times.push(thread_cpu_us() - t);
            std::hint::black_box(&grass);
        }
    }
    times.sort_by(f64::total_cmp);
    let scale = (640.0 * 480.0) / (first.width * first.height) as f64;
    Ok(times[times.len() / 2] * scale)
}

/// This thread's CPU time in µs: the machine is shared, so wall time would count other
/// processes' time slices.
fn thread_cpu_us() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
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
        "| classifier | grass recall | obstacle recall | balanced acc | grass IoU | AUC | +postfilter grass/obst recall | val grass/obst recall | µs/frame 640x480 | train s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let pf = r
            .filtered
            .map(|m| format!("{:.3} / {:.3}", m.grass_recall, m.obstacle_recall))
            .unwrap_or_default();
        println!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.3} / {:.3} | {:.0} | {:.1} |",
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
                "validation": r.val, "postfiltered_test": r.filtered, "cost_us_640x480": r.cost_us,
            })
        })
        .collect();
    let doc = serde_json::json!({
        "data": args.data, "block": args.block, "stride": args.stride, "target": args.target,
        "subsample": args.subsample, "rows": v,
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc)?).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
