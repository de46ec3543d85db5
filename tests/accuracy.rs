//! Issue 7 as a user meets it: the shipped default model, `grassd train` producing the learned
//! (default) kind of model with no options, `grassd eval` comparing classifiers side by side
//! (JSON with AUC, a tradeoff PNG), `grassd calibrate` re-choosing the threshold for a new
//! camera, bad classifier sections rejected with exit code 2, and the learned Segmenter path
//! allocating nothing per frame.
//!
//! The datasets here are generated (green textured grass on the left, a smooth grey-brown
//! obstacle on the right), so the tests run without the shared dataset.

use std::path::{Path, PathBuf};

use grassd::frame::{self, GrayImage, RgbImage};
use grassd::vision::classifier::Classifier;
use grassd::vision::{Model, Segmentation, Segmenter};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::assert_allocates_nothing;
#[path = "common/cli.rs"]
mod cli;
use cli::{grassd, s, stderr, stdout};

fn default_model_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/models/default.json")
}

/// A frame: left half textured green grass, right half a smooth obstacle whose colour is
/// `obstacle`; `gain` scales every channel (another camera's exposure / white balance).
fn synthetic_frame(
    w: usize,
    h: usize,
    seed: u64,
    obstacle: [u8; 3],
    gain: [f32; 3],
) -> (RgbImage, GrayImage) {
    let mut x = seed | 1;
    let mut rnd = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut img = RgbImage::new(w, h);
    let mut mask = GrayImage {
        width: w,
        height: h,
        data: vec![0; w * h],
    };
    let scale = |v: u8, k: usize| (v as f32 * gain[k]).clamp(0.0, 255.0) as u8;
    for yy in 0..h {
        for xx in 0..w {
            // The boundary moves with the frame so blocks of every mix occur.
            let edge = w / 2 + (seed as usize % 5) * 3;
            let (px, m) = if xx < edge {
                let v = (rnd() % 120) as u8;
                ([20 + v / 3, 60 + v, 10 + v / 4], 255)
            } else {
                let v = (rnd() % 6) as u8;
                ([obstacle[0] + v, obstacle[1] + v, obstacle[2] + v], 0)
            };
            img.put_pixel(xx, yy, [scale(px[0], 0), scale(px[1], 1), scale(px[2], 2)]);
            mask.data[yy * w + xx] = m;
        }
    }
    (img, mask)
}

fn write_dataset(root: &Path, frames: usize, gain: [f32; 3]) {
    for i in 0..frames {
        let d = root.join(format!("frame{i:03}"));
        std::fs::create_dir_all(&d).unwrap();
        let obstacle = [[120, 110, 90], [150, 150, 150], [90, 70, 50]][i % 3];
        let (img, mask) = synthetic_frame(128, 96, 11 + i as u64, obstacle, gain);
        frame::save_rgb_png(&d.join("rgb.png"), &img).unwrap();
        frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    }
}

/// Trains with no options but the block size (the synthetic frames are small) and the
/// network's epochs (100, the default, would take minutes in a debug build).
fn train(dir: &Path) -> (PathBuf, PathBuf) {
    let data = dir.join("frames");
    // 40 frames: the grass envelope's ranges, taken from fewer frames, veto more held-out
    // grass (from 20 frames its out-of-fold grass recall was 0.874, under the target).
    write_dataset(&data, 40, [1.0, 1.0, 1.0]);
    let model = dir.join("m.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&model),
        "--block",
        "16",
        "--net-epochs",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    (data, model)
}

#[test]
fn the_shipped_default_model_is_the_learned_kind_with_its_provenance_and_validation_figures() {
    let m = Model::load(&default_model_path()).unwrap();
    let c = m
        .classifier
        .as_ref()
        .expect("default model has a learned classifier");
    assert!(
        matches!(c.classifier, Classifier::Trees(_)),
        "{}",
        c.classifier.kind()
    );
    // ... averaged with the mean of two frame networks, as `grassd train` with no options
    // makes it.
    let term = c
        .network
        .as_ref()
        .expect("the default has the frame networks");
    assert_eq!(term.nets.len(), 2, "an ensemble of two");
    assert!(
        !m.provenance.command.contains("--network"),
        "{}",
        m.provenance.command
    );
    let op = &c.operating_point;
    assert_eq!(op.target_grass_recall, 0.95);
    assert!(op.metrics.grass_recall >= 0.95, "{:?}", op.metrics);
    assert!(op.metrics.blocks > 1000 && op.auc > 0.5 && op.auc <= 1.0);
    assert!(op.chosen_on.contains("validation"), "{}", op.chosen_on);
    assert!(
        m.provenance.command.contains("train"),
        "{}",
        m.provenance.command
    );
    assert!(
        m.provenance.dataset.contains("ycor-dev"),
        "{}",
        m.provenance.dataset
    );
    assert!(
        m.provenance.notes.contains("obstacle recall"),
        "{}",
        m.provenance.notes
    );
    // No shipped model turns an obstacle cell into grass: the isolated-cell post-filter is
    // off in each (`grassd train --postfilter` would store it).
    for name in ["default", "trees", "mower-no-row"] {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/models/{name}.json"));
        let c = Model::load(&path).unwrap().classifier.unwrap();
        assert!(c.postfilter.is_disabled(), "{name}.json flips cells");
        assert!(c.envelope.is_some(), "{name}.json has no grass envelope");
    }
}

#[test]
fn grassd_train_with_no_options_produces_the_default_learned_model_that_separates_the_classes() {
    let dir = tempfile::tempdir().unwrap();
    let (_, model) = train(dir.path());
    let m = Model::load(&model).unwrap();
    let c = m
        .classifier
        .as_ref()
        .expect("learned classifier by default");
    assert_eq!(c.classifier.kind(), "trees");
    // ... averaged with the mean of two frame networks (seeds 0 and 1), at the default blend.
    let term = c.network.as_ref().expect("the frame networks by default");
    assert_eq!(term.blend, 0.5);
    assert_eq!(term.nets.len(), 2, "an ensemble of two by default");
    assert!(
        term.nets
            .iter()
            .all(|n| n.running_mean.iter().any(|&v| v != 0.0)),
        "trained"
    );
    assert_ne!(term.nets[0], term.nets[1]);
    assert!(
        m.provenance
            .notes
            .contains("mean of 2 frame networks (vision::net, 2 epochs, seeds 0..=1, blend 0.5"),
        "{}",
        m.provenance.notes
    );
    assert!(c.postfilter.is_disabled(), "{:?}", c.postfilter);
    // The grass envelope spans the training grass: every grass block of the set lies inside.
    let envelope = c.envelope.as_ref().expect("a grass envelope by default");
    assert_eq!(
        envelope
            .bounds
            .iter()
            .map(|b| b.feature.as_str())
            .collect::<Vec<_>>(),
        grassd::vision::envelope::DEFAULT_FEATURES
    );
    assert!(envelope.grass_blocks > 0);
    assert!(envelope.bounds.iter().all(|b| b.lo < b.hi), "{envelope:?}");
    assert!(
        c.operating_point.metrics.grass_recall >= 0.95,
        "{:?}",
        c.operating_point.metrics
    );
    // Synthetic classes are easy: the learned classifier must reject most obstacles.
    assert!(
        c.operating_point.metrics.obstacle_recall > 0.9,
        "{:?}",
        c.operating_point.metrics
    );

    let thesis = dir.path().join("thesis.json");
    let data = dir.path().join("frames");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&thesis),
        "--block",
        "16",
        "--classifier",
        "thesis",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(Model::load(&thesis).unwrap().classifier.is_none());

    // --no-row: for a camera whose geometry differs from the training camera's.
    let no_row = dir.path().join("no-row.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&no_row),
        "--block",
        "16",
        "--no-row",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = Model::load(&no_row).unwrap();
    let c = m.classifier.unwrap();
    assert!(
        !c.classifier.features().contains(&0),
        "{:?}",
        c.classifier.features()
    );
    assert!(c.classifier.features().contains(&1));
    assert!(m.provenance.notes.contains("without the image-row feature"));
    assert!(
        c.network.is_none(),
        "the network sees the row: --no-row trains none"
    );
    assert!(c.features.coarse_patch, "--no-row keeps the coarse patch");

    // The default trees read the coarse patch; --no-patch leaves it out (and off in the file).
    let first_patch = grassd::vision::features::FIRST_PATCH_FEATURE;
    let d = Model::load(&model).unwrap().classifier.unwrap();
    assert!(d.features.coarse_patch);
    assert!(d.classifier.features().iter().any(|&f| f >= first_patch));
    let no_patch = dir.path().join("no-patch.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&no_patch),
        "--block",
        "16",
        "--no-patch",
        "--no-network",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = Model::load(&no_patch).unwrap();
    let c = m.classifier.unwrap();
    assert!(!c.features.coarse_patch);
    assert!(c.classifier.features().iter().all(|&f| f < first_patch));
    assert!(m.provenance.notes.contains("without the coarse patch"));
}

#[test]
fn grassd_eval_compares_classifiers_side_by_side_with_auc_in_the_json_and_a_curve_png() {
    let dir = tempfile::tempdir().unwrap();
    let (data, model) = train(dir.path());
    let other = dir.path().join("logistic.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&other),
        "--block",
        "16",
        "--classifier",
        "logistic",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let json = dir.path().join("eval.json");
    let curve = dir.path().join("curve.png");
    let o = grassd(&[
        "eval",
        "--data",
        s(&data),
        "--model",
        s(&model),
        "--compare",
        s(&other),
        "--split",
        "all",
        "--json",
        s(&json),
        "--curve",
        s(&curve),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("side by side"), "{out}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let list = j["classifiers"].as_array().unwrap();
    // thesis vote + trees of the model, thesis vote + logistic of the compared model.
    assert_eq!(list.len(), 4, "{list:?}");
    let names: Vec<&str> = list.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert!(
        names[1].starts_with("trees") && names[3].starts_with("logistic"),
        "{names:?}"
    );
    assert!(out.contains("obstR@.95"), "{out}");
    for c in list {
        // A learned classifier carries the grass recall its threshold was chosen for, and eval
        // says so exactly when these frames put it more than 1.5 points off.
        let name = c["name"].as_str().unwrap();
        let said = out.contains(&format!("note: {name} keeps"));
        if c["learned"].as_bool().unwrap() {
            assert_eq!(c["target_grass_recall"].as_f64(), Some(0.95), "{c}");
            let aimed = c["effective_target"].as_f64().unwrap();
            assert!(aimed >= 0.95, "{c}");
            let off = (c["grass_recall"].as_f64().unwrap() - aimed).abs() > 0.015;
            assert_eq!(said, off, "{name}: {out}");
        } else {
            assert!(c["target_grass_recall"].is_null() && c["effective_target"].is_null());
            assert!(!said, "{out}");
        }
        let auc = c["auc"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&auc));
        let curve = c["curve"].as_array().unwrap();
        assert!(!curve.is_empty());
        // Obstacle recall at equal grass recall: at the highest threshold keeping each target
        // of the grass, so at least what any point of the curve meeting the target shows, and
        // never more for a higher target.
        let at = c["at_grass_recall"].as_array().unwrap();
        assert_eq!(at.len(), 3, "{c}");
        let mut previous = f64::INFINITY;
        for a in at {
            let (target, grass, obstacles) = (
                a["target"].as_f64().unwrap(),
                a["grass_recall"].as_f64().unwrap(),
                a["obstacle_recall"].as_f64().unwrap(),
            );
            assert!(grass >= target, "{a}");
            let best_on_curve = curve
                .iter()
                .filter(|p| p["grass_recall"].as_f64().unwrap() >= target)
                .map(|p| p["obstacle_recall"].as_f64().unwrap())
                .fold(0.0, f64::max);
            assert!(obstacles >= best_on_curve - 1e-12, "{a} vs {best_on_curve}");
            assert!(obstacles <= previous, "{at:?}");
            previous = obstacles;
        }
    }
    // The model's decision (the learned classifier) is the `combined` figure.
    assert_eq!(j["combined"]["classifier"], "trees + network");
    assert!(j["auc"].as_f64().unwrap() > 0.9);
    assert!(j["thesis_vote"]["grass_recall"].is_number());
    let png = frame::load_rgb(&curve).unwrap();
    assert_eq!((png.width, png.height), (480, 480));
}

#[test]
fn grassd_calibrate_rechooses_the_threshold_for_a_new_camera_and_meets_the_target_there() {
    let dir = tempfile::tempdir().unwrap();
    let (_, model) = train(dir.path());
    // The "new camera": a strong colour cast and darker exposure.
    let new_cam = dir.path().join("new-camera");
    write_dataset(&new_cam, 6, [0.7, 0.55, 0.8]);
    let out = dir.path().join("recal.json");
    let o = grassd(&[
        "calibrate",
        "--data",
        s(&new_cam),
        "--model",
        s(&model),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = Model::load(&model).unwrap();
    let after = Model::load(&out).unwrap();
    let (b, a) = (before.classifier.unwrap(), after.classifier.unwrap());
    assert_eq!(
        a.classifier, b.classifier,
        "calibration keeps the classifier"
    );
    assert!(
        a.operating_point.chosen_on.contains("calibrate"),
        "{}",
        a.operating_point.chosen_on
    );
    assert!(a.operating_point.effective_target > 0.95);
    // The threshold keeps the effective target of the grass that passes the envelope as it
    // stands for a frame it was not widened to (each frame's against the envelope widened to
    // the other frames' grass); the figures count the rest as missed.
    let held_out: Vec<usize> = stdout(&o)
        .lines()
        .filter(|l| l.contains("labelled grass blocks outside"))
        .find_map(|l| l.split_once("the other frames' grass: "))
        .map(|(_, rest)| {
            rest.split(' ')
                .filter_map(|t| t.parse().ok())
                .take(2)
                .collect()
        })
        .unwrap_or_else(|| panic!("no held-out envelope line: {}", stdout(&o)));
    let [vetoed, grass_blocks] = held_out[..] else {
        panic!("{held_out:?}")
    };
    let m = a.operating_point.metrics;
    assert_eq!(m.tp + m.fn_, grass_blocks);
    assert!(
        m.tp as f64 >= a.operating_point.effective_target * (grass_blocks - vetoed) as f64 - 1e-9,
        "{m:?}, {vetoed} of {grass_blocks} vetoed"
    );
    assert!(after.provenance.notes.contains("re-calibrated"));
    // What the threshold will do on the camera's next frames, by a frame bootstrap: an
    // interval around what it does on these, kept in the model's notes, and a warning when it
    // is too wide to rely on.
    let (line, interval) = stdout(&o)
        .lines()
        .find_map(|l| {
            let (_, rest) =
                l.split_once("next frames, by a bootstrap of calibrating on 6 frames like these")?;
            let nums: Vec<f64> = rest
                .split(|c: char| !(c.is_ascii_digit() || c == '.'))
                .filter_map(|t| t.parse().ok())
                .collect();
            Some((l.to_owned(), nums))
        })
        .unwrap_or_else(|| panic!("no next-frames line: {}", stdout(&o)));
    let [_level, g_lo, g_hi, o_lo, o_hi] = interval[..] else {
        panic!("{line}")
    };
    let m = a.operating_point.metrics;
    assert!(
        g_lo <= m.grass_recall && m.grass_recall <= g_hi,
        "{line} {m:?}"
    );
    assert!(
        o_lo <= m.obstacle_recall && m.obstacle_recall <= o_hi,
        "{line} {m:?}"
    );
    assert!(
        after
            .provenance
            .notes
            .contains(&line[line.find("(90 %").unwrap()..]),
        "{}",
        after.provenance.notes
    );
    assert_eq!(
        stderr(&o).contains("the operating point is uncertain"),
        g_hi - g_lo > 0.15,
        "{line}\n{}",
        stderr(&o)
    );
    assert!(
        a.postfilter.is_disabled(),
        "calibrate turned the post-filter on"
    );
    // The colour cast moves the new camera's grass outside the training grass's ranges; the
    // labelled grass is verified, so the envelope is widened to it (and only widened).
    let widened = stdout(&o)
        .lines()
        .find_map(|l| l.strip_prefix("grass envelope: "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap_or_else(|| panic!("no envelope line: {}", stdout(&o)));
    assert!(widened > 0, "{}", stdout(&o));
    let (eb, ea) = (b.envelope.unwrap(), a.envelope.unwrap());
    assert_eq!(ea.bounds.len(), eb.bounds.len());
    assert!(ea.grass_blocks > eb.grass_blocks);
    for (x, y) in eb.bounds.iter().zip(&ea.bounds) {
        assert_eq!(x.feature, y.feature);
        assert!(y.lo <= x.lo && y.hi >= x.hi, "{x:?} -> {y:?}");
    }
    assert!(eb
        .bounds
        .iter()
        .zip(&ea.bounds)
        .any(|(x, y)| y.lo < x.lo || y.hi > x.hi));
    // A model that rejects under half of the new camera's obstacles is said to be unfit.
    let warned = stderr(&o).contains("does not tell this camera's obstacles from its grass");
    assert_eq!(
        warned,
        a.operating_point.metrics.obstacle_recall < 0.5,
        "{}",
        stderr(&o)
    );
}

/// Too few frames to say how the next ones differ: one frame is calibrated on with the envelope
/// widened to it (no other frame to check it against) and no interval; three near-identical
/// frames (a mower standing still) give a narrow interval, which is not trusted either. Both
/// warn, and frames whose every block is ignored count for nothing.
#[test]
fn grassd_calibrate_on_too_few_frames_warns_whatever_the_interval_says() {
    let dir = tempfile::tempdir().unwrap();
    let (_, model) = train(dir.path());
    let one = dir.path().join("one");
    write_dataset(&one, 1, [0.7, 0.55, 0.8]);
    // An all-ignored frame beside it adds no frame.
    write_dataset(&dir.path().join("ignored"), 1, [1.0, 1.0, 1.0]);
    let ignored = one.join("ignored");
    std::fs::rename(dir.path().join("ignored/frame000"), &ignored).unwrap();
    let mut m = frame::load_gray(&ignored.join("grass_mask.png")).unwrap();
    m.data.fill(128);
    frame::save_gray_png(&ignored.join("grass_mask.png"), &m).unwrap();
    let out = dir.path().join("one.json");
    // Calibrates on `data`; what it printed, (stdout, stderr).
    let calibrate = |data: &Path| {
        let o = grassd(&[
            "calibrate",
            "--data",
            s(data),
            "--model",
            s(&model),
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        (stdout(&o), stderr(&o))
    };
    let (said, warned) = calibrate(&one);
    assert!(said.contains("next frames: not estimated"), "{said}");
    assert!(
        warned.contains("only 1 frame(s) with labelled blocks"),
        "{warned}"
    );
    assert!(!Model::load(&out)
        .unwrap()
        .provenance
        .notes
        .contains("bootstrap"));

    let same = dir.path().join("same");
    for i in 0..3 {
        let d = same.join(format!("copy{i}"));
        std::fs::create_dir_all(&d).unwrap();
        for f in ["rgb.png", "grass_mask.png"] {
            std::fs::copy(one.join("frame000").join(f), d.join(f)).unwrap();
        }
    }
    let (said, warned) = calibrate(&same);
    assert!(
        said.contains("bootstrap of calibrating on 3 frames like these"),
        "{said}"
    );
    assert!(
        warned.contains("only 3 frame(s) with labelled blocks"),
        "{warned}"
    );
}

/// A calibration that leaves a model unable to tell the new camera's obstacles from its grass
/// would put a dangerous model on the mower: it is refused and nothing is written, unless
/// asked for with `--accept-weak` (then written, with the warning). Five of the new camera's
/// six frames have their grass labelled obstacle (and their obstacles ignore): the model
/// passes most of those "obstacles" as grass, yet
/// still tells real obstacles and uniform frames from grass, so grassd would run it. (A
/// calibration grassd would refuse to run is never written: `tests/vision_cli.rs`.)
#[test]
fn grassd_calibrate_refuses_to_write_a_model_that_passes_most_obstacles_unless_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let (_, model) = train(dir.path());
    let swapped = dir.path().join("swapped");
    write_dataset(&swapped, 6, [1.0, 1.0, 1.0]);
    for i in 0..5 {
        let p = swapped.join(format!("frame{i:03}/grass_mask.png"));
        let mut m = frame::load_gray(&p).unwrap();
        m.data.iter_mut().for_each(|v| {
            *v = match *v {
                255 => 0,
                0 => 128,
                other => other,
            }
        });
        frame::save_gray_png(&p, &m).unwrap();
    }
    let out = dir.path().join("weak.json");
    let args = [
        "calibrate",
        "--data",
        s(&swapped),
        "--model",
        s(&model),
        "--out",
        s(&out),
    ];
    let o = grassd(&args);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("does not tell this camera's obstacles from its grass")
            && stderr(&o).contains("--accept-weak"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "a refused calibration wrote its model");

    let o = grassd(&[&args[..], &["--accept-weak"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning"), "{}", stderr(&o));
    let m = Model::load(&out).unwrap();
    let mut seg = grassd::vision::Segmenter::new(&m, 128, 96).unwrap();
    assert!(
        seg.refuse_if_everything_is_grass().is_ok(),
        "written but unusable"
    );
    assert!(
        m.classifier
            .unwrap()
            .operating_point
            .metrics
            .obstacle_recall
            < 0.5
    );
}

#[test]
fn a_model_whose_classifier_reads_a_feature_that_does_not_exist_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(default_model_path()).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
    j["classifier"]["classifier"]["split_feature"][0] = serde_json::json!(999);
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, serde_json::to_string(&j).unwrap()).unwrap();
    let img = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed00.jpg");
    let o = grassd(&[
        "segment",
        s(&img),
        "--model",
        s(&bad),
        "--out",
        s(&dir.path().join("p.png")),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bad.json") && err.contains("split_feature"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn the_learned_segmenter_allocates_nothing_per_frame_and_its_votes_follow_its_decisions() {
    let img =
        frame::load_rgb(&Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed01.jpg"))
            .unwrap();
    let model = Model::load(&default_model_path()).unwrap();
    let mut seg = Segmenter::new(&model, img.width, img.height).unwrap();
    let mut out = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut out).unwrap();
    assert_allocates_nothing(|| seg.segment(img.view(), &mut out).unwrap());
    // Vote 0.5 is the operating point, and without a post-filter a cell is grass exactly
    // where its score reaches the threshold.
    let learned = seg.learned().unwrap();
    let thr = learned.classifier().threshold();
    for (i, &s) in learned.scores().iter().enumerate() {
        assert_eq!(out.votes[i] >= 0.5, s >= thr, "cell {i}");
        assert_eq!(out.grass[i], s >= thr, "cell {i}");
    }
}

/// Uniform surfaces (a tarp, a box, a painted post) are unlike any block the training grass
/// showed. The trees extrapolate beyond their last split, and painted into grass photos about
/// half of such blocks passed as grass (a vision review). The grass envelope
/// (`vision::envelope`) makes each of them an obstacle in both shipped forward/top-down
/// models, and it is what does: without it, the classifier alone passes some of them.
/// Greys with independent noise in each channel (concrete, asphalt, gravel as a camera sees
/// them) are the hard case: per pixel they look as colourful as dull grass; the envelope's
/// colour term is the block's mean colour, where that noise averages out.
#[test]
fn blocks_unlike_any_training_grass_are_obstacles_whatever_the_classifier_scores() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let img = frame::load_rgb(&root.join("fixtures/replay/weed01.jpg")).unwrap();
    let surfaces: [(&str, [u8; 3]); 10] = [
        ("black", [0, 0, 0]),
        ("white", [255, 255, 255]),
        ("red", [220, 30, 30]),
        ("blue", [40, 60, 200]),
        ("yellow", [230, 200, 40]),
        ("dark green", [40, 90, 30]),
        ("brown", [110, 80, 50]),
        ("grey", [128, 128, 128]),
        ("dark grey", [64, 64, 64]),
        ("light grey", [192, 192, 192]),
    ];
    for name in ["default.json", "mower-no-row.json"] {
        let model = Model::load(&root.join("fixtures/models").join(name)).unwrap();
        assert!(
            model.classifier.as_ref().unwrap().envelope.is_some(),
            "{name} has no grass envelope"
        );
        let mut bare = model.clone();
        bare.classifier.as_mut().unwrap().envelope = None;
        let mut seg = Segmenter::new(&model, img.width, img.height).unwrap();
        let mut bare_seg = Segmenter::new(&bare, img.width, img.height).unwrap();
        let g = seg.grid();
        let mut out = Segmentation::new(g);
        seg.segment(img.view(), &mut out).unwrap();
        // Paint into cells the model calls grass, spread over the frame.
        let grass_cells: Vec<usize> = (0..g.len()).filter(|&i| out.grass[i]).collect();
        assert!(
            grass_cells.len() >= 2 * surfaces.len(),
            "{name}: {grass_cells:?}"
        );
        let step = grass_cells.len() / surfaces.len();
        let mut passed_without_envelope = 0;
        for noise in [0u64, 7] {
            let mut x = 0x9e37_79b9_7f4a_7c15u64;
            let mut painted = img.clone();
            for (k, (_, colour)) in surfaces.iter().enumerate() {
                let cell = grass_cells[k * step];
                let (x0, y0) = ((cell % g.cols) * g.stride, (cell / g.cols) * g.stride);
                for yy in y0..y0 + g.block {
                    for xx in x0..x0 + g.block {
                        for (ch, &c) in colour.iter().enumerate() {
                            x ^= x << 13;
                            x ^= x >> 7;
                            x ^= x << 17;
                            // Uniform in -noise..=noise: about 4 levels of spread at 7.
                            let n = (x % (2 * noise + 1)) as i32 - noise as i32;
                            painted.data[(yy * img.width + xx) * 3 + ch] =
                                (c as i32 + n).clamp(0, 255) as u8;
                        }
                    }
                }
            }
            seg.segment(painted.view(), &mut out).unwrap();
            let mut bare_out = Segmentation::new(g);
            bare_seg.segment(painted.view(), &mut bare_out).unwrap();
            for (k, (surface, _)) in surfaces.iter().enumerate() {
                let cell = grass_cells[k * step];
                assert!(
                    !out.grass[cell] && out.votes[cell] == 0.0,
                    "{name}: a {surface} block (noise {noise}) at cell {cell} passed as grass, vote {}",
                    out.votes[cell]
                );
                passed_without_envelope += usize::from(bare_out.grass[cell]);
            }
        }
        assert!(
            passed_without_envelope > 0,
            "{name}: the classifier alone already rejects every painted block"
        );
    }
}

/// Models that call everything grass load without a field being out of range: a threshold
/// below every score, trees whose every leaf is 0 over a high base. Each is refused by the
/// segmenter's probe (uniform black, grey and white frames all grass), naming the file.
#[test]
fn a_model_that_calls_every_block_grass_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(default_model_path()).unwrap();
    let j: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut low = j.clone();
    low["classifier"]["operating_point"]["threshold"] = serde_json::json!(-1e30);
    let mut constant = j;
    let trees = &mut constant["classifier"]["classifier"];
    let leaves = trees["leaf"].as_array().unwrap().len();
    trees["leaf"] = serde_json::json!(vec![0.0; leaves]);
    trees["base"] = serde_json::json!(10.0);
    let img = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed00.jpg");
    for (name, model) in [("low.json", low), ("constant.json", constant)] {
        let path = dir.path().join(name);
        std::fs::write(&path, serde_json::to_string(&model).unwrap()).unwrap();
        let o = grassd(&[
            "segment",
            s(&img),
            "--model",
            s(&path),
            "--out",
            s(&dir.path().join("p.png")),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert!(
            err.contains(name) && err.contains("tells nothing from grass"),
            "{err}"
        );
    }
}

#[test]
fn a_post_filter_level_that_is_not_finite_is_bad_input_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(default_model_path()).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Beyond f32: it would load as -inf, which flips every isolated cell.
    j["classifier"]["postfilter"]["min_own_score"] = serde_json::json!(-1e39);
    let bad = dir.path().join("pf.json");
    std::fs::write(&bad, serde_json::to_string(&j).unwrap()).unwrap();
    let img = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed00.jpg");
    let o = grassd(&[
        "segment",
        s(&img),
        "--model",
        s(&bad),
        "--out",
        s(&dir.path().join("p.png")),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("pf.json") && err.contains("classifier.postfilter.min_own_score"),
        "{err}"
    );
}
