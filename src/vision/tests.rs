//! Tests of the vision core: the production path equals the reference (proptest, bit-exact
//! integers; floats derived by shared code so zero tolerance), and hand-computed cases for each
//! statistic.

use proptest::prelude::*;

use super::kernels;
use super::model::{Model, ModelErrorKind};
use super::reference;
use super::stats::{self, BlockStats, Features, Identifier};
use super::{BlockGrid, Segmentation, Segmenter, VisionError};
use crate::frame::RgbImage;

/// A small deterministic PRNG so a proptest case is one seed, not a huge vector.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// Images with grass-like noise, flat patches, greys and hard edges, so every branch
/// (grey hue, isolated pixels, saturated responses) is hit.
fn random_image(w: usize, h: usize, seed: u64) -> RgbImage {
    let mut rng = Rng(seed | 1);
    let mut img = RgbImage::new(w, h);
    let base = [
        rng.below(256) as i32,
        rng.below(256) as i32,
        rng.below(256) as i32,
    ];
    let amp = [0i32, 3, 12, 40, 128, 255][rng.below(6) as usize];
    let grey_rate = rng.below(4);
    for y in 0..h {
        for x in 0..w {
            let px = match rng.below(16) {
                0 if grey_rate > 0 => {
                    let v = rng.below(256) as u8;
                    [v, v, v]
                }
                1 => [
                    rng.below(256) as u8,
                    rng.below(256) as u8,
                    rng.below(256) as u8,
                ],
                _ => {
                    let mut p = [0u8; 3];
                    let stripe = if (x / 7 + y / 5) % 3 == 0 { 60 } else { 0 };
                    for c in 0..3 {
                        let noise = if amp > 0 {
                            rng.below(2 * amp as u64 + 1) as i32 - amp
                        } else {
                            0
                        };
                        p[c] = (base[c] + noise + stripe).clamp(0, 255) as u8;
                    }
                    p
                }
            };
            img.put_pixel(x, y, px);
        }
    }
    img
}

fn random_model(block: usize, stride: usize, seed: u64) -> Model {
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut m = Model::thesis_default();
    m.block = block;
    m.stride = stride;
    m.edge_threshold = [0.0, 5.0, 10.5, 21.0, 21.4, 40.0][rng.below(6) as usize];
    m.grey_tolerance = [0u8, 0, 3, 20][rng.below(4) as usize];
    m.hue.mean = rng.below(3600) as f64 / 10.0;
    m.hue.sigma = 5.0 + rng.below(400) as f64 / 10.0;
    // Texture means scaled to the block so some identifiers fire.
    let n = (block * block) as f64;
    m.texture.area_h.mean = n * 0.35;
    m.texture.area_h.sigma = n * 0.1;
    m.texture.area_v.mean = n * 0.3;
    m.texture.area_v.sigma = n * 0.1;
    m.texture.centroid_x.mean = (block as f64 - 1.0) / 2.0;
    m.texture.centroid_y.mean = (block as f64 - 1.0) / 2.0;
    m.texture.centroid_x.sigma = 1.0;
    m.texture.centroid_y.sigma = 1.0;
    m.weights.mean_h = 0.05;
    m.weights.mean_v = 0.05;
    // Renormalised to sum 1 (eq. 15), as every model must.
    let sum: f64 = m.weight_array().iter().sum();
    let w = &mut m.weights;
    for v in [
        &mut w.hue,
        &mut w.var_h,
        &mut w.var_v,
        &mut w.area_h,
        &mut w.area_v,
        &mut w.centroid,
        &mut w.mean_h,
        &mut w.mean_v,
    ] {
        *v /= sum;
    }
    m
}

fn assert_segmenter_matches_reference(model: &Model, img: &RgbImage) {
    let (ref_stats, ref_seg) = reference::segment(model, img.view()).expect("reference");
    for k in kernels::available() {
        let mut seg = Segmenter::with_kernels(model, img.width, img.height, k).expect("segmenter");
        let mut out = Segmentation::new(seg.grid());
        seg.segment(img.view(), &mut out).expect("segment");
        assert_eq!(seg.grid(), ref_seg.grid, "kernels {}", k.name);
        for (i, (a, b)) in seg.stats().iter().zip(&ref_stats).enumerate() {
            assert_eq!(a, b, "kernels {} cell {i} of {:?}", k.name, seg.grid());
        }
        assert_eq!(out.grass, ref_seg.grass, "kernels {}", k.name);
        // Bit-exact votes (same f64 sum of the same weights, cast once): tolerance zero.
        let a: Vec<u32> = out.votes.iter().map(|v| v.to_bits()).collect();
        let b: Vec<u32> = ref_seg.votes.iter().map(|v| v.to_bits()).collect();
        assert_eq!(a, b, "kernels {}", k.name);
        // A second frame through the same segmenter must not see state from the first.
        seg.segment(img.view(), &mut out).expect("segment again");
        assert_eq!(seg.stats(), &ref_stats[..]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

    #[test]
    fn production_equals_reference_for_thesis_block_sizes(
        bi in 0usize..4, dw in 0usize..50, dh in 0usize..40, seed in any::<u64>(),
    ) {
        let block = [11, 21, 31, 41][bi];
        let img = random_image(block + dw, block + dh, seed);
        assert_segmenter_matches_reference(&random_model(block, block, seed), &img);
    }

    #[test]
    fn production_equals_reference_for_random_blocks_strides_and_sizes(
        block in 3usize..=24, stride_pick in 0usize..3, w in 3usize..140, h in 3usize..90,
        seed in any::<u64>(),
    ) {
        let stride = match stride_pick { 0 => block, 1 => (block / 2).max(1), _ => block + 3 };
        prop_assume!(block <= w && block <= h);
        let img = random_image(w, h, seed);
        assert_segmenter_matches_reference(&random_model(block, stride, seed), &img);
    }
}

#[test]
fn production_equals_reference_on_a_real_640x480_photo() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed00.jpg");
    let img = crate::frame::load_rgb(&path).expect("fixture");
    assert_segmenter_matches_reference(&Model::thesis_default(), &img);
    let mut m = Model::thesis_default();
    m.block = 21;
    m.stride = 21;
    m.hue.mean = 90.0;
    assert_segmenter_matches_reference(&m, &img);
}

#[test]
fn a_pure_grey_pixel_and_block_have_undefined_hue() {
    // Eq. 3 is 0/0 on the grey line: R = G = B, including black and white.
    assert_eq!(reference::hue_degrees(128, 128, 128, 0), None);
    assert_eq!(reference::hue_degrees(0, 0, 0, 0), None);
    assert_eq!(reference::hue_degrees(255, 255, 255, 0), None);
    // One step off the grey line has a hue, unless the tolerance says grey.
    assert!(reference::hue_degrees(128, 129, 128, 0).is_some());
    assert_eq!(reference::hue_degrees(128, 129, 128, 1), None);
    // A grey block: no pixel is grass-hued, whatever the window (even one covering 0..360).
    let mut m = Model::thesis_default();
    m.block = 5;
    m.stride = 5;
    m.hue.sigma = 1000.0;
    let mut img = RgbImage::new(5, 5);
    img.data.fill(90);
    let (sums, _) = reference::segment(&m, img.view()).unwrap();
    assert_eq!(sums[0].hue_grass, 0);
    let mut seg = Segmenter::new(&m, 5, 5).unwrap();
    let mut out = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut out).unwrap();
    assert_eq!(seg.stats()[0].hue_grass, 0);
}

#[test]
fn hue_of_the_primaries_follows_eq_3_to_7() {
    // Red: num = 0.5((R−G)+(R−B)) = 255, den = sqrt(255² + 255·0) = 255, acos(1) = 0.
    assert_eq!(reference::hue_degrees(255, 0, 0, 0), Some(0));
    // Blue: B > G so h = 2π − acos(0.5·(0 − 255)/255) = 2π − 2π/3 = 4π/3 → 240°.
    let blue = reference::hue_degrees(0, 0, 255, 0).unwrap();
    assert!(blue == 240 || blue == 239, "blue {blue}");
    // Green: acos(−0.5) = 2π/3 → 120° (eq. 7 truncates, so float rounding may give 119).
    let green = reference::hue_degrees(0, 255, 0, 0).unwrap();
    assert!(green == 120 || green == 119, "green {green}");
    // Yellow (R = G, B = 0): num = 0.5(0 + 255) = 127.5, den = sqrt(0 + 255·255) = 255,
    // acos(0.5) = π/3 → 60°.
    let yellow = reference::hue_degrees(255, 255, 0, 0).unwrap();
    assert!(yellow == 60 || yellow == 59, "yellow {yellow}");
    // Scale invariance (eq. 4–6 normalise): (200,100,50) and (100,50,25) share a hue.
    assert_eq!(
        reference::hue_degrees(200, 100, 50, 0),
        reference::hue_degrees(100, 50, 25, 0)
    );
    // Truncation, not rounding: (200,100,50): num = 0.5(100+150) = 125,
    // den = sqrt(100² + 150·50) = sqrt(17500) = 132.288, acos(0.94491) = 19.107° → 19.
    assert_eq!(reference::hue_degrees(200, 100, 50, 0), Some(19));
}

/// A 5x5 image whose columns 0–1 are black and 2–4 white, one 5x5 block, threshold 21.
fn stripe_block() -> (Model, RgbImage) {
    let mut m = Model::thesis_default();
    m.block = 5;
    m.stride = 5;
    let mut img = RgbImage::new(5, 5);
    for y in 0..5 {
        for x in 2..5 {
            img.put_pixel(x, y, [255, 255, 255]);
        }
    }
    (m, img)
}

#[test]
fn a_vertical_edge_gives_the_hand_computed_statistics() {
    let (m, img) = stripe_block();
    // S = 0 for x < 2 and 765 for x >= 2; every row alike, so the 3-row column sum cs = 3S.
    // Gx(x) = cs(x+1) − cs(x−1) with border replicate:
    //   x=0: cs(1) − cs(0) = 0;  x=1: cs(2) − cs(0) = 2295;  x=2: cs(3) − cs(1) = 2295;
    //   x=3: cs(4) − cs(2) = 0;  x=4: cs(4) − cs(3) = 0.     Gy = 0 everywhere.
    // Binary h: columns 1 and 2 on all 5 rows (2295 > 3·21), all connected: w = 10.
    let n = 25.0;
    let w = 10.0;
    let var_h = (w - w * w / n) / (n - 1.0); // eq. 10: (10 − 4)/24 = 0.25
    let mean_h = 10.0 * 2295.0 / (3.0 * n); // Σ Gx / 3 / n = 306 (intensity units)
    let (cx, cy) = (
        5.0 * (1.0 + 2.0) / w,
        2.0 * (0.0 + 1.0 + 2.0 + 3.0 + 4.0) / w,
    ); // (1.5, 2)
    for k in kernels::available() {
        let mut seg = Segmenter::with_kernels(&m, 5, 5, k).unwrap();
        let mut out = Segmentation::new(seg.grid());
        seg.segment(img.view(), &mut out).unwrap();
        let s = seg.stats()[0];
        assert_eq!(
            s,
            BlockStats {
                hue_grass: 0,
                area_h: 10,
                area_v: 0,
                sum_gx: 10 * 2295,
                sum_gy: 0,
                m00: 10,
                m10: 15,
                m01: 20,
            },
            "kernels {}",
            k.name
        );
        let f = Features::from_stats(&s, 25);
        assert_eq!(f.var_h, var_h);
        assert_eq!(var_h, 0.25);
        assert_eq!(f.var_v, 0.0);
        assert_eq!(f.area_h, 10.0);
        assert_eq!(f.mean_h, mean_h);
        assert_eq!(f.mean_h, 306.0);
        assert_eq!(f.centroid, Some((cx, cy)));
        assert_eq!(f.centroid, Some((1.5, 2.0)));
    }
}

#[test]
fn the_grayscale_texture_is_signed() {
    // White-to-black (left to right) flips every Gx: the mean becomes −306, the binary area
    // (|Gx| > t) stays 10.
    let (m, mut img) = stripe_block();
    for p in img.data.iter_mut() {
        *p = 255 - *p;
    }
    let (sums, _) = reference::segment(&m, img.view()).unwrap();
    assert_eq!(sums[0].sum_gx, -10 * 2295);
    assert_eq!(sums[0].area_h, 10);
    assert_eq!(Features::from_stats(&sums[0], 25).mean_h, -306.0);
}

#[test]
fn the_edge_threshold_is_strict_on_the_exact_intensity() {
    // A step of 21 intensity levels: S jumps by 63, so |Gx(S)| = 3·63 = 189 = 3·(3·21),
    // i.e. |Gx(I)| = 63 > 21. A step of 7 levels: |Gx(I)| = 21, not above 21.
    let mut m = Model::thesis_default();
    m.block = 5;
    m.stride = 5;
    for (step, want) in [(21u8, 10u32), (7, 0), (8, 10)] {
        let mut img = RgbImage::new(5, 5);
        for y in 0..5 {
            for x in 2..5 {
                img.put_pixel(x, y, [step, step, step]);
            }
        }
        let (sums, _) = reference::segment(&m, img.view()).unwrap();
        assert_eq!(sums[0].area_h, want, "step {step}");
    }
}

#[test]
fn unconnected_pixels_are_removed_and_connected_ones_kept() {
    // 5x4 binary image:      after removal:
    //   1 . . . .              . . . . .      (0,0) alone: removed
    //   . . . 1 .              . . . 1 .      (3,1)-(4,2) diagonal pair: kept
    //   . . . . 1              . . . . 1
    //   1 1 . . .              1 1 . . .      (0,3)-(1,3) pair: kept
    let bin: Vec<bool> = [
        1, 0, 0, 0, 0, //
        0, 0, 0, 1, 0, //
        0, 0, 0, 0, 1, //
        1, 1, 0, 0, 0,
    ]
    .iter()
    .map(|&v| v == 1)
    .collect();
    let out = reference::remove_unconnected(&bin, 5, 4);
    let want: Vec<bool> = [
        0, 0, 0, 0, 0, //
        0, 0, 0, 1, 0, //
        0, 0, 0, 0, 1, //
        1, 1, 0, 0, 0,
    ]
    .iter()
    .map(|&v| v == 1)
    .collect();
    assert_eq!(out, want);
}

#[test]
fn hue_says_grass_only_above_half_of_the_block() {
    // 4x4 block (n = 16) of grey pixels with k green ones: grass by hue iff k > 8.
    let mut m = Model::thesis_default();
    m.block = 4;
    m.stride = 4;
    m.hue.mean = 120.0;
    m.hue.sigma = 10.0;
    for (k, want) in [(8usize, false), (9, true)] {
        let mut img = RgbImage::new(4, 4);
        img.data.fill(100);
        for i in 0..k {
            img.put_pixel(i % 4, i / 4, [40, 160, 40]);
        }
        let (sums, _) = reference::segment(&m, img.view()).unwrap();
        assert_eq!(sums[0].hue_grass as usize, k);
        let d = stats::decisions(&m, &sums[0], 16);
        assert_eq!(d[Identifier::Hue.index()], want, "k = {k}");
    }
}

#[test]
fn an_empty_block_has_no_centroid_and_the_centroid_identifier_says_obstacle() {
    let s = BlockStats::default();
    let f = Features::from_stats(&s, 961);
    assert_eq!(f.centroid, None);
    assert_eq!(f.var_h, 0.0);
    let d = stats::decisions(&Model::thesis_default(), &s, 961);
    assert!(!d[Identifier::Centroid.index()]);
}

#[test]
fn the_vote_reproduces_the_worked_example_of_eq_15() {
    // Five measures a–e: a..d = 1/6, e = 1/3; a, c, e say grass → L = 1/6 + 1/6 + 1/3 = 2/3.
    let w = [
        1.0 / 6.0,
        1.0 / 6.0,
        1.0 / 6.0,
        1.0 / 6.0,
        1.0 / 3.0,
        0.0,
        0.0,
        0.0,
    ];
    let d = [true, false, true, false, true, false, false, false];
    assert!((stats::vote(&w, &d) - 2.0 / 3.0).abs() < 1e-15);
}

#[test]
fn the_default_weights_are_table_3_normalised_over_six_identifiers_as_in_table_4() {
    // Table 3 α for hue, VarH, VarV, AH, AV, (x,y); eq. 14 normalised by their sum.
    let alpha = [0.7750, 0.9416, 0.8916, 0.9083, 0.9083, 0.8916];
    let sum: f64 = alpha.iter().sum();
    let w = Model::thesis_default().weight_array();
    for i in 0..6 {
        assert!((alpha[i] / sum - w[i]).abs() < 1e-4, "identifier {i}");
    }
    assert_eq!(w[6], 0.0);
    assert_eq!(w[7], 0.0);
    // Table 1: grass area 350.59 of 961 px gives eq. 10 variance 0.2321, Table 1 Var 0.231
    // (a mean of per-block variances is not the variance of the mean area; close enough).
    assert!((stats::binary_variance(351, 961) - 0.231).abs() < 0.002);
}

#[test]
fn the_grid_covers_only_whole_blocks() {
    let g = BlockGrid::new(640, 480, 31, 31).unwrap();
    assert_eq!((g.cols, g.rows), (20, 15)); // 620 and 465 px covered
    assert_eq!(g.origin(21), (31, 31));
    assert_eq!(g.covered_width(), 620);
    assert!(matches!(
        BlockGrid::new(30, 480, 31, 31),
        Err(VisionError::BlockTooLarge { block: 31, .. })
    ));
    assert!(matches!(
        Segmenter::new(&Model::thesis_default(), 640, 20),
        Err(VisionError::BlockTooLarge { .. })
    ));
}

#[test]
fn segment_rejects_a_frame_of_the_wrong_size() {
    let mut seg = Segmenter::new(&Model::thesis_default(), 64, 64).unwrap();
    let mut out = Segmentation::new(seg.grid());
    let img = RgbImage::new(64, 63);
    assert!(matches!(
        seg.segment(img.view(), &mut out),
        Err(VisionError::ImageSize { got_height: 63, .. })
    ));
}

#[test]
fn the_published_vote_threshold_is_the_thesis_vote_s_or_a_learned_models_operating_point() {
    let mut thesis = Model::thesis_default();
    thesis.vote_threshold = 0.3;
    assert_eq!(thesis.published_vote_threshold(), 0.3);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut learned = Model::load(&root.join("fixtures/models/default.json")).unwrap();
    // `train --vote-threshold 0.3` stores 0.3; the learned path ignores it (vote >= 0.5).
    learned.vote_threshold = 0.3;
    assert_eq!(learned.published_vote_threshold(), 0.5);
}

#[test]
fn a_model_survives_save_and_load() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.json");
    let m = Model::thesis_default();
    m.save(&p).unwrap();
    assert_eq!(Model::load(&p).unwrap(), m);
}

#[test]
fn model_errors_name_the_file_and_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.json");
    let missing = Model::load(&p).unwrap_err().to_string();
    assert!(
        missing.contains("bad.json") && missing.contains("cannot read"),
        "{missing}"
    );

    std::fs::write(&p, "{ not json").unwrap();
    let e = Model::load(&p).unwrap_err();
    assert!(matches!(e.kind, ModelErrorKind::Parse(_)));
    assert!(e.to_string().contains("bad.json"));

    // Valid JSON, a value of the wrong type deep inside: the key that holds it is named.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("fixtures/models/default.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["classifier"]["classifier"]["split_feature"][3] = (-1).into();
    std::fs::write(&p, v.to_string()).unwrap();
    let e = Model::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("wrong type or shape: in `classifier`") && e.contains("expected u16"),
        "{e}"
    );

    let mut v: serde_json::Value =
        serde_json::from_str(&Model::thesis_default().to_json_string()).unwrap();
    v["version"] = 7.into();
    std::fs::write(&p, v.to_string()).unwrap();
    let msg = Model::load(&p).unwrap_err().to_string();
    assert!(msg.contains("unsupported model version 7"), "{msg}");

    v["version"] = 1.into();
    v["hue"]["sigma"] = (-1.0).into();
    std::fs::write(&p, v.to_string()).unwrap();
    let msg = Model::load(&p).unwrap_err().to_string();
    assert!(
        msg.contains("invalid value") && msg.contains("hue.sigma"),
        "{msg}"
    );

    v["hue"]["sigma"] = 3.0.into();
    v["block"] = 2.into();
    std::fs::write(&p, v.to_string()).unwrap();
    let msg = Model::load(&p).unwrap_err().to_string();
    assert!(msg.contains("block = 2"), "{msg}");

    // A key twice in one object (serde_json alone keeps the last), at any depth.
    let good = Model::thesis_default().to_json_string();
    for (find, twice) in [
        ("\"block\": 31,", "\"block\": 31, \"block\": 62,"),
        ("\"mean\":", "\"mean\": 1.0, \"mean\":"),
    ] {
        assert!(good.contains(find), "{find}");
        std::fs::write(&p, good.replacen(find, twice, 1)).unwrap();
        let msg = Model::load(&p).unwrap_err().to_string();
        let key = find.split('"').nth(1).unwrap();
        assert!(
            msg.contains("bad.json")
                && msg.contains(&format!("key {key:?} appears twice in one object at line")),
            "{msg}"
        );
    }
    std::fs::write(&p, &good).unwrap();
    Model::load(&p).unwrap();
}

#[test]
fn the_hue_table_agrees_with_the_reference_for_every_colour_difference() {
    let mut m = Model::thesis_default();
    m.hue.mean = 100.0;
    m.grey_tolerance = 2;
    let lut = kernels::build_hue_table(&m).bits;
    let mut rng = Rng(12345);
    for _ in 0..20000 {
        let (r, g, b) = (
            rng.below(256) as u8,
            rng.below(256) as u8,
            rng.below(256) as u8,
        );
        let want = stats::hue_in_window(&m.hue, reference::hue_degrees(r, g, b, 2));
        assert_eq!(kernels::hue_bit(&lut, r, g, b) == 1, want, "{r},{g},{b}");
    }
}

#[test]
fn the_default_model_fixture_is_the_thesis_model() {
    // `REGENERATE=1 cargo test --lib vision::tests::the_default_model` rewrites the file.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/models/thesis-31x31.model.json");
    if std::env::var_os("REGENERATE").is_some() {
        Model::thesis_default().save(&path).unwrap();
        return; // rewritten from the code: comparing it with the code would check nothing
    }
    assert_eq!(Model::load(&path).unwrap(), Model::thesis_default());
}

#[test]
fn the_hue_sector_form_exists_for_the_thesis_window_and_matches_the_table() {
    // Thesis window 180.04 ± 2·30.08 → integer hues 120..=240 (arc of 121°, convex).
    let t = kernels::build_hue_table(&Model::thesis_default());
    let s = t.sector.expect("thesis window has a sector form");
    assert!(s.convex);
    // Narrow (16-bit) coefficients suffice for this window.
    assert!(
        [s.p1, s.q1, s.p2, s.q2]
            .iter()
            .all(|v| v.abs() <= i16::MAX as i32),
        "{s:?}"
    );
    // Pure green (R = B < G) lies on the 120° boundary ray: the table decides, the sector
    // form was chosen to agree with it.
    let want = kernels::hue_bit(&t.bits, 10, 200, 10) == 1;
    assert_eq!(s.inside(10 - 200, 200 - 10), want);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    #[test]
    fn the_hue_sector_form_agrees_with_the_table_whenever_it_exists(
        mean in 0.0f64..360.0, sigma in 0.5f64..120.0, tol in 0u8..6,
    ) {
        let mut m = Model::thesis_default();
        m.hue.mean = mean;
        m.hue.sigma = sigma;
        m.grey_tolerance = tol;
        let t = kernels::build_hue_table(&m);
        if let Some(s) = t.sector {
            for d1 in (-255i32..=255).step_by(3) {
                for d2 in -255i32..=255 {
                    if kernels::spread(d1, d2) <= 255 {
                        let idx = (d1 + 255) as usize * 512 + (d2 + 255) as usize;
                        let bit = (t.bits[idx / 64] >> (idx % 64)) & 1 == 1;
                        prop_assert_eq!(s.inside(d1, d2), bit, "d1 {} d2 {}", d1, d2);
                    }
                }
            }
        }
    }
}

#[test]
fn a_segmenter_can_move_to_a_worker_thread() {
    fn is_send<T: Send>() {}
    is_send::<Segmenter>();
    let img = random_image(64, 48, 3);
    let m = random_model(16, 16, 3);
    let mut seg = Segmenter::new(&m, 64, 48).unwrap();
    let stats = std::thread::spawn(move || {
        let mut out = Segmentation::new(seg.grid());
        seg.segment(img.view(), &mut out).unwrap();
        seg.stats().to_vec()
    })
    .join()
    .unwrap();
    assert_eq!(
        stats,
        reference::segment(&m, random_image(64, 48, 3).view())
            .unwrap()
            .0
    );
}

/// One pixel for every reachable `(R−G, G−B)` (plus grey and the primaries), as one long row.
fn every_colour_difference() -> Vec<u8> {
    let mut row = Vec::new();
    for d1 in -255i32..=255 {
        for d2 in -255i32..=255 {
            if kernels::spread(d1, d2) > 255 {
                continue;
            }
            // Smallest G with R = G + d1 and B = G − d2 inside 0..=255.
            let g = 0.max(-d1).max(d2);
            row.extend_from_slice(&[(g + d1) as u8, g as u8, (g - d2) as u8]);
        }
    }
    row
}

#[test]
fn every_kernel_set_decides_hue_like_the_table_for_every_colour_difference() {
    let row = every_colour_difference();
    let w = row.len() / 3;
    let mut models = vec![Model::thesis_default()];
    for (mean, sigma, tol) in [
        (100.0, 20.0, 0u8),
        (350.0, 10.0, 2),
        (200.0, 60.0, 0),
        (60.0, 50.0, 5),
    ] {
        let mut m = Model::thesis_default();
        m.hue.mean = mean;
        m.hue.sigma = sigma;
        m.grey_tolerance = tol;
        models.push(m);
    }
    for m in &models {
        let table = kernels::build_hue_table(m);
        let mut want_s = vec![0u16; w];
        let mut want_bits = vec![0u64; w.div_ceil(64) + 1];
        (kernels::scalar().intensity_hue)(&row, &table, &mut want_s, &mut want_bits);
        for x in 0..w {
            let (r, g, b) = (row[3 * x], row[3 * x + 1], row[3 * x + 2]);
            let bit = (want_bits[x / 64] >> (x % 64)) & 1;
            assert_eq!(
                bit,
                kernels::hue_bit(&table.bits, r, g, b),
                "scalar at {r},{g},{b}"
            );
        }
        for k in kernels::available() {
            let mut s = vec![0u16; w];
            let mut bits = vec![0u64; w.div_ceil(64) + 1];
            (k.intensity_hue)(&row, &table, &mut s, &mut bits);
            assert_eq!(s, want_s, "kernels {}", k.name);
            assert_eq!(bits, want_bits, "kernels {} model hue {:?}", k.name, m.hue);
        }
    }
}

/// Random binary row of `w` pixels packed 64 per word, with one spare zero word (the layout
/// the segmenter hands the kernels: bits past the row are zero).
fn random_bits(w: usize, density: u64, rng: &mut Rng) -> Vec<u64> {
    let mut v = vec![0u64; w.div_ceil(64) + 1];
    for x in 0..w {
        if rng.below(16) < density {
            v[x / 64] |= 1 << (x % 64);
        }
    }
    v
}

fn bit(row: &[u64], x: usize) -> bool {
    (row[x / 64] >> (x % 64)) & 1 == 1
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

    /// The 32-pixel pair kernel (thesis-like windows) and the 16-pixel fallback (other
    /// windows, grey tolerance) against the scalar kernel, at every width and vector tail.
    #[test]
    fn every_kernel_set_computes_intensity_and_hue_bits_like_the_scalar_kernel(
        w in 1usize..300, seed in any::<u64>(),
    ) {
        let row = random_image(w, 1, seed).data;
        let mut models = vec![Model::thesis_default(), random_model(11, 11, seed)];
        models[1].grey_tolerance = [0u8, 0, 3][(seed % 3) as usize];
        for m in &models {
            let table = kernels::build_hue_table(m);
            let mut want_s = vec![0u16; w];
            let mut want_bits = vec![0u64; w.div_ceil(64) + 1];
            (kernels::scalar().intensity_hue)(&row, &table, &mut want_s, &mut want_bits);
            for k in kernels::available() {
                // Garbage first: every element and word must be written.
                let mut s = vec![0xABCDu16; w];
                let mut bits = vec![u64::MAX; w.div_ceil(64) + 1];
                (k.intensity_hue)(&row, &table, &mut s, &mut bits);
                prop_assert_eq!(&s, &want_s, "kernels {} S, width {}", k.name, w);
                prop_assert_eq!(&bits, &want_bits, "kernels {} hue, width {}", k.name, w);
            }
        }
    }

    /// The register-assembled 64-pixel Prewitt loop, its 16-pixel and scalar tails, against
    /// the scalar kernel for every width (border replicate at both ends) and threshold.
    #[test]
    fn every_kernel_set_thresholds_prewitt_rows_like_the_scalar_kernel(
        w in 1usize..400, t_pick in 0usize..5, seed in any::<u64>(),
    ) {
        let mut rng = Rng(seed | 1);
        let t = [0i16, 20, 63, 500, 2295][t_pick];
        let mut row = || -> Vec<u16> {
            let flat = rng.below(766) as u16;
            (0..w)
                .map(|_| if rng.below(4) == 0 { flat } else { rng.below(766) as u16 })
                .collect()
        };
        let (up, mid, down) = (row(), row(), row());
        let words = w.div_ceil(64) + 1;
        let mut want_h = vec![0u64; words];
        let mut want_v = vec![0u64; words];
        (kernels::scalar().gradient)(w, &up, &mid, &down, t, &mut want_h, &mut want_v);
        for x in 0..w {
            let xl = x.saturating_sub(1);
            let xr = (x + 1).min(w - 1);
            let gx = (up[xr] + mid[xr] + down[xr]) as i32 - (up[xl] + mid[xl] + down[xl]) as i32;
            let gy = (down[xl] + down[x] + down[xr]) as i32 - (up[xl] + up[x] + up[xr]) as i32;
            prop_assert_eq!(bit(&want_h, x), gx.abs() > t as i32, "scalar h at {}", x);
            prop_assert_eq!(bit(&want_v, x), gy.abs() > t as i32, "scalar v at {}", x);
        }
        for k in kernels::available() {
            let mut bh = vec![u64::MAX; words];
            let mut bv = vec![u64::MAX; words];
            (k.gradient)(w, &up, &mid, &down, t, &mut bh, &mut bv);
            prop_assert_eq!(&bh, &want_h, "kernels {} h, width {}", k.name, w);
            prop_assert_eq!(&bv, &want_v, "kernels {} v, width {}", k.name, w);
        }
    }

    /// Unconnected removal and the per-cell areas / M00 / M10 (the one-chunk paths for cells
    /// of <= 32 and <= 64 px and the multi-chunk path) against a per-pixel oracle.
    #[test]
    fn every_kernel_set_cleans_and_sums_cells_like_a_per_pixel_oracle(
        block in 1usize..=80, stride in 1usize..=80, extra in 0usize..150,
        density in 1u64..15, seed in any::<u64>(),
    ) {
        let w = block + extra;
        let mut rng = Rng(seed | 1);
        let rows: Vec<Vec<u64>> = (0..6).map(|_| random_bits(w, density, &mut rng)).collect();
        let span = kernels::CellSpan { cols: (w - block) / stride + 1, stride, block };
        let words = w.div_ceil(64);
        let rows3 = kernels::CleanRows {
            up_h: &rows[0], cur_h: &rows[1], dn_h: &rows[2],
            up_v: &rows[3], cur_v: &rows[4], dn_v: &rows[5], words,
        };
        // Oracle: a set pixel stays when any of its 8 neighbours (inside the row) is set.
        let clean = |up: &[u64], cur: &[u64], dn: &[u64], x: usize| {
            bit(cur, x) && (x.saturating_sub(1)..=(x + 1).min(w - 1)).any(|n| {
                bit(up, n) || bit(dn, n) || (n != x && bit(cur, n))
            })
        };
        let mut want = vec![kernels::CellRow::default(); span.cols];
        let mut want_pc = vec![0u32; span.cols];
        for (c, o) in want.iter_mut().enumerate() {
            for lx in 0..block {
                let x = c * stride + lx;
                let h = clean(&rows[0], &rows[1], &rows[2], x);
                let v = clean(&rows[3], &rows[4], &rows[5], x);
                o.area_h += h as u32;
                o.area_v += v as u32;
                o.m00 += (h || v) as u32;
                o.m10 += if h || v { lx as u64 } else { 0 };
                want_pc[c] += bit(&rows[1], x) as u32;
            }
        }
        for k in kernels::available() {
            let mut ch = vec![u64::MAX; words + 1];
            let mut cv = vec![u64::MAX; words + 1];
            let mut out = vec![kernels::CellRow { area_h: 7, area_v: 7, m00: 7, m10: 7 }; span.cols];
            (k.clean_cells)(rows3, span, &mut ch, &mut cv, &mut out);
            prop_assert_eq!(&out, &want, "kernels {} block {} stride {} width {}", k.name, block, stride, w);
            for x in 0..w {
                prop_assert_eq!(bit(&ch, x), clean(&rows[0], &rows[1], &rows[2], x), "{} h at {}", k.name, x);
            }
            let mut pc = vec![99u32; span.cols];
            (k.cell_popcounts)(&rows[1], span, &mut pc);
            prop_assert_eq!(&pc, &want_pc, "kernels {} popcounts", k.name);
        }
    }
}
