//! The vision tools as a user runs them (`grassd segment/train/eval`), on the replay fixtures
//! and on small datasets generated here, plus the bad-input contract (message names the file
//! and the reason, exit code 2) and the Segmenter's zero-allocation promise.

use std::path::{Path, PathBuf};

use grassd::frame::{self, GrayImage, RgbImage};
use grassd::vision::{Model, Segmentation, Segmenter};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::assert_allocates_nothing;
#[path = "common/cli.rs"]
mod cli;
use cli::{assert_bad_input, fixture, grassd, s, stderr};

/// A model that suits the replay photos' green grass (hue ~90°) so the mask has both classes.
fn green_model(dir: &Path) -> (Model, PathBuf) {
    let mut m = Model::thesis_default();
    m.hue.mean = 75.0;
    m.hue.sigma = 20.0;
    m.texture.area_h.mean = 450.0;
    m.texture.area_h.sigma = 60.0;
    let p = dir.join("green.model.json");
    m.save(&p).expect("save model");
    (m, p)
}

#[test]
fn segment_writes_a_four_pane_panel_whose_mask_pane_is_the_library_mask() {
    let dir = tempfile::tempdir().unwrap();
    let (model, model_path) = green_model(dir.path());
    let image = fixture("replay/weed03.jpg");
    let out = dir.path().join("panel.png");
    let o = grassd(&[
        "segment",
        s(&image),
        "--model",
        s(&model_path),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));

    let img = frame::load_rgb(&image).unwrap();
    let mut seg = Segmenter::new(&model, img.width, img.height).unwrap();
    let mut want = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut want).unwrap();
    let grass = want.grass.iter().filter(|g| **g).count();
    assert!(
        grass > 0 && grass < want.grass.len(),
        "fixture should have both classes, {grass}"
    );

    let panel = frame::load_rgb(&out).unwrap();
    assert_eq!((panel.width, panel.height), (4 * img.width, img.height));
    let g = seg.grid();
    for i in 0..g.len() {
        let (x0, y0) = g.origin(i);
        let expect = if want.grass[i] { 255 } else { 0 };
        for y in y0..y0 + g.block {
            for x in x0..x0 + g.block {
                assert_eq!(
                    panel.pixel(2 * img.width + x, y),
                    [expect; 3],
                    "cell {i} at {x},{y}"
                );
            }
        }
        // The vote pane carries the vote as grey.
        assert_eq!(panel.pixel(img.width + x0, y0), [want.vote_u8(i); 3]);
    }
    // The input pane is the input.
    assert_eq!(panel.pixel(10, 10), img.pixel(10, 10));
}

#[test]
fn a_missing_image_is_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.jpg");
    assert_bad_input(&["segment", s(&missing)], &["nope.jpg", "cannot read"]);
}

#[test]
fn a_truncated_image_is_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("replay/weed00.jpg")).unwrap();
    let cut = dir.path().join("truncated.jpg");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    assert_bad_input(&["segment", s(&cut)], &["truncated.jpg", "truncated JPEG"]);
    let png = dir.path().join("whole.png");
    frame::save_rgb_png(
        &png,
        &frame::load_rgb(&fixture("replay/weed00.jpg")).unwrap(),
    )
    .unwrap();
    let bytes = std::fs::read(&png).unwrap();
    let cut = dir.path().join("truncated.png");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_bad_input(
        &["segment", s(&cut)],
        &["truncated.png", "not a readable PNG or JPEG"],
    );
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"this is not a png").unwrap();
    assert_bad_input(&["segment", s(&junk)], &["junk.png", "not a readable"]);
}

#[test]
fn a_broken_model_file_is_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("broken.json");
    std::fs::write(&p, "{\"format\": \"grassd-vision-model\", ").unwrap();
    let img = fixture("replay/weed00.jpg");
    assert_bad_input(
        &["segment", s(&img), "--model", s(&p)],
        &["broken.json", "not valid JSON"],
    );
    let missing = dir.path().join("absent.json");
    assert_bad_input(
        &["segment", s(&img), "--model", s(&missing)],
        &["absent.json", "cannot read"],
    );
    let mut v: serde_json::Value =
        serde_json::from_str(&Model::thesis_default().to_json_string()).unwrap();
    v["texture"]["area_h"]["sigma"] = serde_json::json!(-3.0);
    std::fs::write(&p, v.to_string()).unwrap();
    assert_bad_input(
        &["segment", s(&img), "--model", s(&p)],
        &["broken.json", "texture.area_h"],
    );
}

#[test]
fn a_model_of_another_version_is_bad_input_naming_the_file_and_version() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("future.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&Model::thesis_default().to_json_string()).unwrap();
    v["version"] = serde_json::json!(2);
    std::fs::write(&p, v.to_string()).unwrap();
    let img = fixture("replay/weed00.jpg");
    assert_bad_input(
        &["segment", s(&img), "--model", s(&p)],
        &["future.json", "unsupported model version 2"],
    );
}

#[test]
fn every_model_flag_takes_the_built_in_name_and_refuses_an_unknown_one() {
    let dir = tempfile::tempdir().unwrap();
    let (images, masks) = (dir.path().join("img"), dir.path().join("msk"));
    for d in [&images, &masks] {
        std::fs::create_dir_all(d).unwrap();
    }
    for i in 0..3 {
        let (img, mask) = synthetic_frame(124, 124, 7 + i);
        frame::save_rgb_png(&images.join(format!("shot{i}.png")), &img).unwrap();
        frame::save_gray_png(&masks.join(format!("shot{i}.png")), &mask).unwrap();
    }
    let out = dir.path().join("t.json");
    let data = [
        "--images",
        s(&images),
        "--masks",
        s(&masks),
        "--out",
        s(&out),
    ];
    // calibrate re-chooses the built-in model's vote threshold (it read the name as a
    // missing file before).
    let mut args = vec!["calibrate", "--model", "builtin:thesis", "--accept-weak"];
    args.extend(data);
    let o = grassd(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(Model::load(&out).unwrap().classifier.is_none());
    let img = images.join("shot0.png");
    for cmd in [&["segment", s(&img)][..], &["calibrate"][..]] {
        let mut args = cmd.to_vec();
        if cmd == ["calibrate"] {
            args.extend(data);
        }
        args.extend(["--model", "builtin:nope"]);
        assert_bad_input(&args, &["no built-in model is called \"builtin:nope\""]);
    }
}

#[test]
fn calibrate_refuses_patch_folders_for_a_model_with_a_frame_network() {
    let dir = tempfile::tempdir().unwrap();
    let patches = dir.path().join("patches");
    write_patch_folders(&patches, 4, 3);
    let out = dir.path().join("c.json");
    let model = fixture("models/default.json");
    assert_bad_input(
        &[
            "calibrate",
            "--data",
            s(&patches),
            "--model",
            s(&model),
            "--out",
            s(&out),
        ],
        &["averages a frame network, which sees whole frames: patch folders cannot calibrate it"],
    );
    assert!(!out.exists());
}

#[test]
fn a_block_larger_than_the_image_is_bad_input_naming_the_image() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.png");
    frame::save_rgb_png(&small, &RgbImage::new(20, 40)).unwrap();
    assert_bad_input(
        &["segment", s(&small)],
        &[
            "small.png",
            "block of 31x31 px does not fit in a 20x40 image",
        ],
    );
}

#[test]
fn a_frame_of_one_block_is_named_as_the_cause_when_a_model_calls_it_all_grass() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = dir.path().join("tiny.png");
    frame::save_rgb_png(&tiny, &synthetic_frame(31, 31, 5).0).unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/models/trees.json");
    assert_bad_input(
        &["segment", s(&tiny), "--model", model],
        &[
            // The frame first, not "invalid model": the model is fine.
            "tiny.png: the 31x31 frame holds only 1 block(s) of 31 px",
            "calls every block grass",
            "trees.json",
        ],
    );
    let err = stderr(&grassd(&["segment", s(&tiny), "--model", model]));
    assert!(!err.contains("invalid model"), "{err}");
}

/// Grass-like texture on the left (noisy green), flat grey obstacle on the right, an ignored
/// stripe at the bottom.
fn synthetic_frame(w: usize, h: usize, seed: u64) -> (RgbImage, GrayImage) {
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
    for yy in 0..h {
        for xx in 0..w {
            let (px, m) = if xx < w / 2 {
                let v = (rnd() % 120) as u8;
                ([20 + v / 3, 60 + v, 10 + v / 4], 255)
            } else {
                let v = 120 + (rnd() % 3) as u8;
                ([v, v + 1, v + 2], 0)
            };
            img.put_pixel(xx, yy, px);
            mask.data[yy * w + xx] = if yy >= h - 8 { 128 } else { m };
        }
    }
    (img, mask)
}

fn write_frames_dataset(root: &Path, frames: usize) {
    for i in 0..frames {
        let d = root.join(format!("frame{i:03}"));
        std::fs::create_dir_all(&d).unwrap();
        let (img, mask) = synthetic_frame(96, 72, 7 + i as u64);
        frame::save_rgb_png(&d.join("rgb.png"), &img).unwrap();
        frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    }
}

#[test]
fn train_with_no_test_split_learns_from_the_frames_the_hash_would_hold_out() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 12);
    let split = |extra: &[&str]| {
        let out = dir.path().join("m.json");
        let mut args = vec![
            "train",
            "--data",
            s(&data),
            "--out",
            s(&out),
            "--classifier",
            "thesis",
        ];
        args.extend(extra);
        let o = grassd(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let notes = Model::load(&out).unwrap().provenance.notes;
        let counts = notes
            .split(" frames")
            .next()
            .unwrap()
            .rsplit(": ")
            .next()
            .unwrap()
            .to_owned();
        (counts, notes)
    };
    let (held, _) = split(&[]);
    let (all, notes) = split(&["--no-test-split"]);
    // Names hash the same either way: the held-out test frames move to the training split.
    let n = |c: &str, part: &str| -> usize {
        c.split(" / ")
            .find(|p| p.ends_with(part))
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(n(&held, "test") > 0, "{held}");
    assert_eq!(n(&all, "test"), 0, "{all}");
    assert_eq!(
        n(&all, "train"),
        n(&held, "train") + n(&held, "test"),
        "{held} / {all}"
    );
    assert_eq!(n(&all, "validation"), n(&held, "validation"));
    assert!(notes.contains("--no-test-split"), "{notes}");
    // eval warns that such a model's test split is not held out.
    let model = dir.path().join("m.json");
    let err = stderr(&grassd(&["eval", "--data", s(&data), "--model", s(&model)]));
    assert!(err.contains("was trained with --no-test-split"), "{err}");
}

#[test]
fn train_stores_the_isolated_cell_post_filter_only_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 16);
    // The synthetic obstacles lie outside the grass envelope: scored -inf, they leave no
    // levels for the filter. A strip of grass labelled obstacle in every fourth frame gives
    // it obstacle scores inside the envelope to take its levels from.
    for i in (0..16).step_by(4) {
        let p = data.join(format!("frame{i:03}")).join("grass_mask.png");
        let mut m = frame::load_gray(&p).unwrap();
        let w = m.width;
        for row in m.data.chunks_exact_mut(w).take(16) {
            row[..w / 2].fill(0);
        }
        frame::save_gray_png(&p, &m).unwrap();
    }
    for (extra, on) in [(None, false), (Some("--postfilter"), true)] {
        let model = dir.path().join("m.json");
        let mut args = vec![
            "train",
            "--data",
            s(&data),
            "--out",
            s(&model),
            "--block",
            "16",
            "--no-network",
        ];
        args.extend(extra);
        let o = grassd(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let pf = Model::load(&model).unwrap().classifier.unwrap().postfilter;
        assert_eq!(!pf.is_disabled(), on, "{extra:?}: {pf:?}");
    }
}

#[test]
fn train_then_eval_on_frame_folders_prints_both_tables_and_the_json_shape() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 16);
    let model = dir.path().join("m.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&model),
        "--block",
        "16",
        "--no-network",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = Model::load(&model).unwrap();
    assert_eq!(m.block, 16);
    assert!(m.provenance.command.contains("train"));
    assert!(m.provenance.dataset.contains("frames"));
    assert!((m.weight_array().iter().sum::<f64>() - 1.0).abs() < 1e-9);

    let json = dir.path().join("eval.json");
    let plots = dir.path().join("plots");
    let o = grassd(&[
        "eval",
        "--data",
        s(&data),
        "--model",
        s(&model),
        "--split",
        "all",
        "--json",
        s(&json),
        "--plots",
        s(&plots),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("Table 2 layout") && out.contains("Table 5 layout"),
        "{out}"
    );
    assert!(out.contains("Combined (75% voting)"));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // 96x72 frames, 16 px blocks: 6x4 cells, the bottom row is half ignored (kept).
    assert_eq!(j["blocks"], 16 * 24);
    for key in [
        "grass_recall",
        "obstacle_recall",
        "balanced_accuracy",
        "grass_iou",
    ] {
        assert!(j["combined"][key].is_number(), "combined.{key}: {j}");
        assert!(j["identifiers"]["hue"][key].is_number(), "hue.{key}");
    }
    // The synthetic classes are separable by hue: the trained model must find that.
    assert!(
        j["identifiers"]["hue"]["balanced_accuracy"]
            .as_f64()
            .unwrap()
            > 0.95,
        "{j}"
    );
    assert!(
        j["combined"]["balanced_accuracy"].as_f64().unwrap() > 0.9,
        "{j}"
    );
    for name in [
        "variance_h_vs_v",
        "mean_texture_h_vs_v",
        "area_h_vs_v",
        "centroid_x_vs_y",
    ] {
        let p = plots.join(format!("{name}_block16.png"));
        assert_eq!(frame::load_rgb(&p).unwrap().width, 480, "{}", p.display());
    }
}

/// `n` 31x31 patches per class in `grass/` and `fence/` (the patches layout), cut from the
/// two halves of synthetic frames seeded from `seed`.
fn write_patch_folders(patches: &Path, n: u64, seed: u64) {
    for class in ["grass", "fence"] {
        std::fs::create_dir_all(patches.join(class)).unwrap();
    }
    for i in 0..n {
        let (half, _) = synthetic_frame(64, 31, seed + i);
        let mut grass = RgbImage::new(31, 31);
        let mut fence = RgbImage::new(31, 31);
        for y in 0..31 {
            for x in 0..31 {
                grass.put_pixel(x, y, half.pixel(x, y));
                fence.put_pixel(x, y, half.pixel(x + 33, y));
            }
        }
        frame::save_rgb_png(&patches.join(format!("grass/g{i}.png")), &grass).unwrap();
        frame::save_rgb_png(&patches.join(format!("fence/f{i}.png")), &fence).unwrap();
    }
}

#[test]
fn eval_reads_paired_folders_and_class_patch_folders() {
    let dir = tempfile::tempdir().unwrap();
    let (images, masks, patches) = (
        dir.path().join("img"),
        dir.path().join("msk"),
        dir.path().join("patches"),
    );
    for d in [&images, &masks] {
        std::fs::create_dir_all(d).unwrap();
    }
    for i in 0..3 {
        let (img, mask) = synthetic_frame(64, 64, 99 + i);
        frame::save_rgb_png(&images.join(format!("shot{i}.png")), &img).unwrap();
        frame::save_gray_png(&masks.join(format!("shot{i}.png")), &mask).unwrap();
    }
    write_patch_folders(&patches, 3, 5);
    let json = dir.path().join("paired.json");
    let o = grassd(&[
        "eval",
        "--images",
        s(&images),
        "--masks",
        s(&masks),
        "--split",
        "all",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // 64x64 with 31 px blocks: 2x2 cells per frame; no block is mostly ignored.
    assert_eq!(j["blocks"], 3 * 4);
    // A mask folder that is not there is named as the folder, not as the first image's mask.
    let gone = dir.path().join("no-such-masks");
    assert_bad_input(
        &[
            "eval",
            "--images",
            s(&images),
            "--masks",
            s(&gone),
            "--split",
            "all",
        ],
        &["no-such-masks: cannot list folder"],
    );

    let o = grassd(&[
        "eval",
        "--data",
        s(&patches),
        "--split",
        "all",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(j["blocks"], 6);
    let c = &j["combined"];
    assert_eq!(c["tp"].as_u64().unwrap() + c["fn"].as_u64().unwrap(), 3);
    assert_eq!(c["tn"].as_u64().unwrap() + c["fp"].as_u64().unwrap(), 3);
}

#[test]
fn train_on_patch_folders_leaves_the_frame_network_out_unless_asked() {
    // The network learns a frame's context and rows from whole frames with masks; patches
    // of one surface each teach it neither.
    let dir = tempfile::tempdir().unwrap();
    let patches = dir.path().join("patches");
    write_patch_folders(&patches, 40, 300);
    let model = dir.path().join("m.json");
    let o = grassd(&["train", "--data", s(&patches), "--out", s(&model)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("patch folders: the trees alone"),
        "{}",
        stderr(&o)
    );
    let c = Model::load(&model).unwrap().classifier.unwrap();
    assert_eq!(c.classifier.kind(), "trees");
    assert!(c.network.is_none(), "no network from patches by default");
    // Asked for, it is trained, with a warning that says what it cannot learn there.
    let asked = dir.path().join("asked.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&patches),
        "--out",
        s(&asked),
        "--network",
        "--net-epochs",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning: --network on patch folders"),
        "{}",
        stderr(&o)
    );
    let c = Model::load(&asked).unwrap().classifier.unwrap();
    assert!(c.network.is_some());
}

#[test]
fn frames_too_small_for_the_network_are_bad_input_naming_the_frame_and_train_without_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    for i in 0..6 {
        let d = data.join(format!("f{i}"));
        std::fs::create_dir_all(&d).unwrap();
        let (img, mask) = synthetic_frame(12, 40, 3 + i);
        frame::save_rgb_png(&d.join("rgb.png"), &img).unwrap();
        frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    }
    let out = dir.path().join("m.json");
    let args = [
        "train",
        "--data",
        s(&data),
        "--block",
        "4",
        "--out",
        s(&out),
    ];
    let net = [&args[..], &["--net-epochs", "1", "--net-members", "1"]].concat();
    assert_bad_input(
        &net,
        &[
            "rgb.png: 12x40 is too small to train the network on",
            "at least 16x16",
        ],
    );
    let o = grassd(&[&args[..], &["--no-network"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(Model::load(&out)
        .unwrap()
        .classifier
        .unwrap()
        .network
        .is_none());
}

#[test]
fn a_mask_of_the_wrong_size_is_bad_input_naming_the_mask() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("data").join("f1");
    std::fs::create_dir_all(&d).unwrap();
    let (img, _) = synthetic_frame(64, 64, 3);
    frame::save_rgb_png(&d.join("rgb.png"), &img).unwrap();
    let (_, mask) = synthetic_frame(64, 48, 3);
    frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    assert_bad_input(
        &[
            "eval",
            "--data",
            s(&dir.path().join("data")),
            "--split",
            "all",
        ],
        &["grass_mask.png", "mask is 64x48", "rgb.png is 64x64"],
    );
}

#[test]
fn the_segmenter_allocates_nothing_per_frame() {
    let img = frame::load_rgb(&fixture("replay/weed01.jpg")).unwrap();
    let model = Model::thesis_default();
    let mut seg = Segmenter::new(&model, img.width, img.height).unwrap();
    let mut out = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut out).unwrap();
    assert_allocates_nothing(|| seg.segment(img.view(), &mut out).unwrap());
}

#[test]
fn eval_reads_ycor_dev_frames_when_the_shared_dataset_is_present() {
    // Optional: the shared dataset is outside the repository and must not be copied into it.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/ycor-dev/train");
    let root = if root.is_dir() {
        root
    } else {
        PathBuf::from("/work/shared/datasets/ycor-dev/train")
    };
    if !root.is_dir() {
        println!("skipped: {} not present", root.display());
        return;
    }
    // Only a quick smoke check on a few frames copied by reference (symlinks) to keep it fast.
    let dir = tempfile::tempdir().unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(&root).unwrap().flatten().take(12) {
        #[cfg(unix)]
        std::os::unix::fs::symlink(e.path(), dir.path().join(e.file_name())).unwrap();
        n += 1;
    }
    assert!(n > 0);
    let json = dir.path().join("e.json");
    let o = grassd(&[
        "eval",
        "--data",
        s(dir.path()),
        "--split",
        "all",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(j["blocks"].as_u64().unwrap() > 0);
    for key in ["grass_recall", "obstacle_recall"] {
        let v = j["combined"][key]
            .as_f64()
            .unwrap_or_else(|| panic!("no combined.{key} in {j}"));
        assert!((0.0..=1.0).contains(&v), "{key} = {v}");
    }
}

/// A frames dataset of 2 frames whose masks go through `edit` first.
fn frames_with_masks(root: &Path, edit: impl Fn(&mut GrayImage)) {
    for i in 0..2 {
        let d = root.join(format!("frame{i:03}"));
        std::fs::create_dir_all(&d).unwrap();
        let (img, mut mask) = synthetic_frame(96, 72, 7 + i as u64);
        edit(&mut mask);
        frame::save_rgb_png(&d.join("rgb.png"), &img).unwrap();
        frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    }
}

#[test]
fn a_mask_that_is_not_0_128_255_greyscale_is_bad_input_naming_the_mask_and_the_pixel() {
    let dir = tempfile::tempdir().unwrap();
    // A 0/1 mask: read by value it would be "not grass" everywhere.
    let ones = dir.path().join("ones");
    frames_with_masks(&ones, |m| {
        m.data.iter_mut().for_each(|v| *v = (*v == 255) as u8)
    });
    assert_bad_input(
        &["eval", "--data", s(&ones), "--split", "all"],
        &[
            "frame000/grass_mask.png",
            "not a grass mask",
            "pixel (0, 0) is 1",
        ],
    );
    // A colour mask: by luma, green grass would turn into "ignore".
    let colour = dir.path().join("colour");
    frames_with_masks(&colour, |_| {});
    let (_, mask) = synthetic_frame(96, 72, 7);
    let mut rgb = RgbImage::new(96, 72);
    for (i, &v) in mask.data.iter().enumerate() {
        rgb.put_pixel(i % 96, i / 96, [0, v, 0]);
    }
    frame::save_rgb_png(&colour.join("frame000/grass_mask.png"), &rgb).unwrap();
    assert_bad_input(
        &["eval", "--data", s(&colour), "--split", "all"],
        &[
            "frame000/grass_mask.png",
            "not a grass mask",
            "the colour (0, 255, 0) in a Rgb8 image",
        ],
    );
}

#[test]
fn a_frame_folder_without_its_mask_is_bad_input_not_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 3);
    std::fs::remove_file(data.join("frame001/grass_mask.png")).unwrap();
    assert_bad_input(
        &["eval", "--data", s(&data), "--split", "all"],
        &["frame001/rgb.png", "frame folder has no mask"],
    );
}

#[test]
fn a_frame_folder_without_its_image_or_with_two_is_bad_input_not_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 3);
    std::fs::remove_file(data.join("frame001/rgb.png")).unwrap();
    assert_bad_input(
        &["eval", "--data", s(&data), "--split", "all"],
        &["frame001", "has no image file"],
    );
    std::fs::copy(data.join("frame000/rgb.png"), data.join("frame001/rgb.png")).unwrap();
    std::fs::copy(data.join("frame000/rgb.png"), data.join("frame002/rgb.jpg")).unwrap();
    assert_bad_input(
        &["eval", "--data", s(&data), "--split", "all"],
        &["frame002", "more than one image (rgb.jpg, rgb.png)"],
    );
}

#[test]
fn eval_on_masks_that_label_nothing_is_bad_input_not_a_table_of_nan() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("void");
    frames_with_masks(&data, |m| m.data.fill(128));
    assert_bad_input(
        &["eval", "--data", s(&data), "--split", "all"],
        &["no labelled blocks in the 2 frame(s)"],
    );
}

/// `grassd calibrate` of the shipped default model on `data` (with `extra` options) is bad
/// input saying `said`, and writes nothing.
fn calibrate_is_refused(data: &Path, extra: &[&str], said: &[&str]) {
    let out = data.with_extension("calibrated.json");
    let model = fixture("models/default.json");
    let mut args = vec![
        "calibrate",
        "--data",
        s(data),
        "--model",
        s(&model),
        "--out",
        s(&out),
    ];
    args.extend(extra);
    assert_bad_input(&args, said);
    assert!(
        !out.exists(),
        "a refused calibration wrote {}",
        out.display()
    );
}

#[test]
fn calibrate_without_obstacle_blocks_is_bad_input_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("all-grass");
    frames_with_masks(&data, |m| m.data.fill(255));
    calibrate_is_refused(&data, &[], &["no obstacle blocks"]);
    // Masks of ignore only: said so, not "no obstacle blocks".
    let ignored = dir.path().join("all-ignore");
    frames_with_masks(&ignored, |m| m.data.fill(128));
    calibrate_is_refused(
        &ignored,
        &[],
        &["no labelled block: every block is mostly ignore (128)"],
    );
}

/// `--accept-weak` writes a model that passes most of a camera's obstacles, but never one that
/// grassd itself would refuse to run: here the masks call the top half of every real frame
/// grass and the bottom half obstacle, the threshold for 95 % grass recall falls below every
/// score, and the model would call every block grass even in uniform frames.
#[test]
fn calibrate_never_writes_a_model_that_calls_everything_grass_even_when_weak_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("top-half");
    for i in 0..6 {
        let d = data.join(format!("f{i}"));
        std::fs::create_dir_all(&d).unwrap();
        let jpg = fixture(&format!("replay/weed{i:02}.jpg"));
        std::fs::copy(&jpg, d.join("rgb.jpg")).unwrap();
        let img = frame::load_rgb(&jpg).unwrap();
        let mut mask = GrayImage {
            width: img.width,
            height: img.height,
            data: vec![0; img.width * img.height],
        };
        let half = img.width * (img.height / 2);
        mask.data[..half].fill(255);
        frame::save_gray_png(&d.join("grass_mask.png"), &mask).unwrap();
    }
    calibrate_is_refused(
        &data,
        &["--accept-weak"],
        &[
            "re-calibrated",
            "it calls every block grass",
            "nothing written to",
            "grassd would refuse to run it",
        ],
    );
}

#[test]
fn outputs_that_cannot_be_written_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 2);
    let missing = dir.path().join("no-such-folder");
    let json = missing.join("eval.json");
    let model = missing.join("model.json");
    assert_bad_input(
        &[
            "eval",
            "--data",
            s(&data),
            "--split",
            "all",
            "--json",
            s(&json),
        ],
        &["--json", "no-such-folder", "does not exist"],
    );
    assert_bad_input(
        &[
            "train",
            "--data",
            s(&data),
            "--block",
            "16",
            "--out",
            s(&model),
        ],
        &["--out", "no-such-folder", "does not exist"],
    );
    // A benchmark of 100000 frames (minutes) is not run to find that at its end.
    let dump = missing.join("stats.json");
    assert_bad_input(
        &[
            "bench",
            "vision",
            "--frames",
            "100000",
            "--dump-stats",
            s(&dump),
        ],
        &["--dump-stats", "no-such-folder", "does not exist"],
    );
}

#[test]
fn models_whose_scores_cannot_be_trusted_are_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixture("models/default.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Weights that sum past 1: votes beyond 0..1, the threshold meaningless.
    let mut heavy = json.clone();
    heavy["weights"]["hue"] = serde_json::json!(5.0);
    // No trees: every block scores the base, one verdict (all "grass" here) for the frame.
    let mut treeless = json.clone();
    for key in ["split_feature", "split_threshold", "leaf"] {
        treeless["classifier"]["classifier"][key] = serde_json::json!([]);
    }
    // A tree base that overflows the 32-bit score: every block +inf, all "grass".
    json["classifier"]["classifier"]["base"] = serde_json::json!(1e300);
    for (name, model, says) in [
        ("heavy.json", heavy, "weights sum to"),
        ("treeless.json", treeless, "holds no trees"),
        ("overflow.json", json, "overflow a 32-bit score"),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, serde_json::to_string(&model).unwrap()).unwrap();
        assert_bad_input(
            &[
                "segment",
                s(&fixture("replay/weed00.jpg")),
                "--model",
                s(&path),
                "--out",
                s(&dir.path().join("p.png")),
            ],
            &[name, says],
        );
    }
}

/// A misspelt key anywhere inside a learned classifier is refused with its name, not ignored
/// (an ignored key silently falls back to a default the model was not validated with).
#[test]
fn a_misspelt_key_inside_a_learned_classifier_is_bad_input_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixture("models/default.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (path, key) in [
        (&["features"][..], "subsampel"),
        (&["operating_point"][..], "treshold"),
        (&["classifier"][..], "learning_rate"),
    ] {
        let mut bad = json.clone();
        let mut at = &mut bad["classifier"];
        for p in path {
            at = &mut at[*p];
        }
        at[key] = serde_json::json!(1);
        let file = dir.path().join(format!("{key}.json"));
        std::fs::write(&file, serde_json::to_string(&bad).unwrap()).unwrap();
        assert_bad_input(
            &[
                "segment",
                s(&fixture("replay/weed00.jpg")),
                "--model",
                s(&file),
                "--out",
                s(&dir.path().join("p.png")),
            ],
            &[&format!("{key}.json"), key],
        );
    }
}

#[test]
fn options_that_would_fail_after_the_work_are_bad_input_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 2);
    let model = dir.path().join("m.json");
    assert_bad_input(
        &[
            "segment",
            s(&fixture("replay/weed00.jpg")),
            "--out",
            s(&dir.path().join("panel")),
        ],
        &["--out", "must end in .png"],
    );
    assert_bad_input(
        &[
            "eval",
            "--data",
            s(&data),
            "--split",
            "all",
            "--curve",
            s(&dir.path().join("curve")),
        ],
        &["--curve", "must end in .png"],
    );
    for (extra, says) in [
        (
            ["--target-recall", "2"],
            "--target-recall 2 must be in (0, 1]",
        ),
        (["--block", "3"], "--block 3: a learned classifier samples"),
    ] {
        let mut args = vec!["train", "--data", s(&data), "--out", s(&model)];
        args.extend(extra);
        assert_bad_input(&args, &[says]);
    }
    assert!(!model.exists(), "nothing trained");
}

#[test]
fn segment_into_a_folder_and_an_alpha_no_better_than_chance_are_bad_input_up_front() {
    let dir = tempfile::tempdir().unwrap();
    assert_bad_input(
        &[
            "segment",
            s(&fixture("replay/weed00.jpg")),
            "--out",
            s(dir.path()),
        ],
        &["--out", "is a folder"],
    );
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 2);
    for alpha in ["NaN", "2", "-1", "0.2"] {
        assert_bad_input(
            &[
                "train",
                "--data",
                s(&data),
                "--block",
                "16",
                "--out",
                s(&dir.path().join("m.json")),
                &format!("--min-alpha={alpha}"),
            ],
            &["--min-alpha", "must be in 0.5..1"],
        );
    }
}

#[test]
fn a_block_larger_than_every_training_image_is_bad_input_not_a_model_of_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 3);
    let out = dir.path().join("m.json");
    assert_bad_input(
        &[
            "train",
            "--data",
            s(&data),
            "--block",
            "100",
            "--out",
            s(&out),
        ],
        &["--block 100", "larger than every training image"],
    );
    assert!(!out.exists(), "no model is written");
}

#[test]
fn training_on_frames_that_are_all_grass_says_so_rather_than_blaming_the_identifiers() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("all-grass");
    frames_with_masks(&data, |m| m.data.fill(255));
    let out = dir.path().join("m.json");
    assert_bad_input(
        &[
            "train",
            "--data",
            s(&data),
            "--block",
            "16",
            "--out",
            s(&out),
        ],
        &["validation split", "0 obstacle blocks", "alpha needs both"],
    );
    assert!(!out.exists(), "no model is written");
}

#[test]
fn train_with_an_ensemble_of_networks_writes_a_model_that_segments_with_it_and_allocates_nothing_per_frame(
) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 16);
    let model = dir.path().join("m.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&model),
        "--block",
        "16",
        "--network",
        "--net-epochs",
        "3",
        "--net-blend",
        "0.4",
        "--net-members",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("8 frame networks alongside"),
        "{}",
        stderr(&o)
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("trees + network"), "{out}");
    let m = Model::load(&model).unwrap();
    let bc = m.classifier.as_ref().expect("a learned classifier");
    let term = bc
        .network
        .as_ref()
        .expect("the network is in the model file");
    assert_eq!(term.blend, 0.4);
    assert_eq!(term.nets.len(), 2, "two members");
    for n in &term.nets {
        assert_eq!(
            n.params.len(),
            grassd::vision::net::Layout::len(),
            "a whole network"
        );
        // Trained: batch norm's running statistics moved off their initial 0 and 1.
        assert!(n.running_mean.iter().any(|&v| v != 0.0));
    }
    assert_ne!(term.nets[0], term.nets[1], "each member from its own seed");
    // Member 0 is the network one member from the same seed gives: training is
    // deterministic per seed, and an ensemble only adds members.
    let single = dir.path().join("one.json");
    let o = grassd(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&single),
        "--block",
        "16",
        "--network",
        "--net-epochs",
        "3",
        "--net-blend",
        "0.4",
        "--net-members",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let one = Model::load(&single).unwrap();
    let one = one.classifier.as_ref().unwrap().network.as_ref().unwrap();
    assert_eq!(one.nets.len(), 1);
    assert_eq!(one.nets[0], term.nets[0]);
    assert!(
        m.provenance.notes.contains(
            "averaged with the mean of 2 frame networks (vision::net, 3 epochs, seeds 0..=1"
        ),
        "{}",
        m.provenance.notes
    );

    // The daemon's segmenter runs it, allocating nothing once warm.
    let (img, _) = synthetic_frame(96, 72, 99);
    let mut seg = Segmenter::new(&m, img.width, img.height).unwrap();
    let mut seg_out = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut seg_out).unwrap();
    assert_allocates_nothing(|| seg.segment(img.view(), &mut seg_out).unwrap());

    // eval names it and scores the separable synthetic classes well.
    let json = dir.path().join("eval.json");
    let o = grassd(&[
        "eval",
        "--data",
        s(&data),
        "--model",
        s(&model),
        "--split",
        "all",
        "--json",
        s(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&json).unwrap();
    assert!(text.contains("trees + network"), "{text}");

    // A model file whose network is broken is bad input naming the key.
    let mut j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    j["classifier"]["network"]["nets"][1]["running_var"][2] = serde_json::json!(-1.0);
    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, serde_json::to_string(&j).unwrap()).unwrap();
    assert_bad_input(
        &[
            "segment",
            s(&fixture("replay/weed00.jpg")),
            "--model",
            s(&broken),
            "--out",
            s(&dir.path().join("p.png")),
        ],
        &[
            "broken.json",
            "classifier.network.nets[1].running_var[2] is negative",
        ],
    );
}

#[test]
fn network_options_that_cannot_work_are_bad_input_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frames");
    write_frames_dataset(&data, 4);
    let out = dir.path().join("m.json");
    let train = |extra: &[&str], says: &[&str]| {
        let mut args = vec!["train", "--data", s(&data), "--out", s(&out)];
        args.extend_from_slice(extra);
        assert_bad_input(&args, says);
        assert!(!out.exists(), "nothing written for {extra:?}");
    };
    train(
        &["--network", "--classifier", "thesis"],
        &["--network", "--classifier thesis"],
    );
    train(
        &["--net-seed", "3", "--classifier", "thesis"],
        &["--net-seed", "--classifier thesis"],
    );
    train(&["--net-blend", "0"], &["--net-blend 0", "above 0"]);
    train(&["--network", "--net-epochs", "0"], &["--net-epochs 0"]);
    train(&["--net-members", "0"], &["--net-members 0", "1..=4"]);
    train(&["--net-members", "5"], &["--net-members 5", "1..=4"]);
    // The trees train the network by default; another classifier only on --network, so a
    // network setting without it would be silently unused.
    train(
        &["--classifier", "logistic", "--net-epochs", "5"],
        &["--net-epochs", "--network", "--classifier logistic"],
    );
    train(
        &["--no-network", "--net-blend", "0.3"],
        &["--net-blend", "--no-network"],
    );
    // The network reads the image row, which --no-row is to leave out.
    train(&["--no-row", "--network"], &["--no-row", "image row"]);
}

/// A tool whose reader goes away (`grassd freespace --synthetic | head -0`) ends by SIGPIPE as
/// Unix tools do, without a panic message.
#[test]
fn a_closed_stdout_pipe_ends_a_tool_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
        .args(["freespace", "--synthetic"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(
        o.status.signal(),
        Some(libc::SIGPIPE),
        "{:?} {err}",
        o.status
    );
}

#[test]
fn bench_vision_paces_its_frames_at_the_rate_asked_and_says_so() {
    let started = std::time::Instant::now();
    let o = grassd(&["bench", "vision", "--frames", "5", "--pace", "50"]);
    let out = cli::stdout(&o);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.contains("5 frames paced at 50 fps"), "{out}");
    assert!(out.contains("ms_per_frame="), "{out}");
    // Each of the 5 frames waits for its 20 ms slot: a floor set by the sleeps, not a speed.
    assert!(started.elapsed() >= std::time::Duration::from_millis(100));
    let o = grassd(&["bench", "vision", "--frames", "2"]);
    assert!(
        cli::stdout(&o).contains("2 frames back to back"),
        "{}",
        stderr(&o)
    );
    // A learned model's step is also timed by its own steps, as the frames ran.
    let model = format!(
        "{}/fixtures/models/default.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let o = grassd(&["bench", "vision", "--frames", "3", "--model", &model]);
    let out = cli::stdout(&o);
    assert!(o.status.success(), "{}", stderr(&o));
    let steps = out
        .split_once("per step of the learned path (median over the 3 frames timed):\n")
        .unwrap_or_else(|| panic!("{out}"))
        .1;
    for (line, name) in steps
        .lines()
        .zip(["features", "classifier", "networks", "decisions"])
    {
        let ms: f64 = line
            .trim()
            .strip_prefix(name)
            .and_then(|v| v.trim().strip_suffix(" ms"))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("{name} in {out}"));
        // The default model has all four steps (a model without networks: tests/daemon.rs).
        assert!(ms > 0.0, "{name}: {ms} ms in {out}");
    }
}

/// A `RUST_LOG` that is not a filter (a typo) does not silently change what is logged: the
/// tool says so and logs with its default, and does its job.
#[test]
fn a_rust_log_that_is_not_a_filter_is_named_in_a_warning_and_the_default_is_used() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("panel.png");
    // Not a filter at all; and a misspelt level, which read as a target would silence
    // everything.
    for typo in ["[[[", "inof"] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args([
                "segment",
                s(&fixture("replay/weed00.jpg")),
                "--out",
                s(&out),
            ])
            .env("RUST_LOG", typo)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("RUST_LOG {typo:?} is not a log filter")),
            "{}",
            stderr(&o)
        );
        assert!(out.exists());
    }
}
