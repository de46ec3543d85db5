//! Geometry integration tests: the camera model against trigonometry, calibration files,
//! per-camera projection and six-camera fusion, the synthetic scene end to end, the plot.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use grassd::geometry::{
    fuse, BinSpec, CalibrationConfig, CameraCalibration, GroundProjector, PolarScan, Pose,
};
use grassd::msg::bin_kind;
use grassd::vision::BlockGrid;

const F_DFK: f64 = 4.0 / 0.0056;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn dfk_at_origin() -> CameraCalibration {
    CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0))
}

fn full_grid() -> BlockGrid {
    BlockGrid::new(640, 480, 32, 32).unwrap()
}

// ---------------------------------------------------------------------------------------
// (1) analytic

#[test]
fn the_dfk_image_centre_lands_0_75_m_straight_ahead_at_45_degrees_down() {
    let m = dfk_at_origin().model();
    let (x, y) = m.pixel_to_ground(319.5, 239.5).unwrap();
    assert!((x - 0.75).abs() < 1e-9, "x = {x}");
    assert!(y.abs() < 1e-9, "y = {y}");
}

#[test]
fn the_dfk_bottom_and_top_image_edges_land_where_trigonometry_says() {
    let m = dfk_at_origin().model();
    let half = (240.0 / F_DFK).atan();
    let near = 0.75 / (PI / 4.0 + half).tan();
    let far = 0.75 / (PI / 4.0 - half).tan();
    assert!((near - 0.373).abs() < 0.001 && (far - 1.509).abs() < 0.001);
    // bottom edge of the last pixel row and top edge of the first, on the centre column
    let (xb, yb) = m.pixel_to_ground(319.5, 479.5).unwrap();
    let (xt, yt) = m.pixel_to_ground(319.5, -0.5).unwrap();
    assert!((xb - near).abs() < 1e-9, "bottom {xb} vs {near}");
    assert!((xt - far).abs() < 1e-9, "top {xt} vs {far}");
    assert!(yb.abs() < 1e-9 && yt.abs() < 1e-9);
    // centre of the bottom pixel row and of the top one
    let bottom_row = 0.75 / (PI / 4.0 + (239.5 / F_DFK).atan()).tan();
    assert!((m.pixel_to_ground(319.5, 479.0).unwrap().0 - bottom_row).abs() < 1e-9);
    // Pixels at or above the horizon (45° up from the axis = 714 px above the centre) miss.
    assert!(m.pixel_to_ground(319.5, 239.5 - F_DFK - 1.0).is_none());

    // The projector's footprint straight ahead is the same interval (the ground lines of image
    // rows are perpendicular to +x, so in the bin [0°, 0.5°) the limits are within cos 0.5°).
    let bins = BinSpec::default();
    let p = GroundProjector::with_grid(&dfk_at_origin(), full_grid(), &bins).unwrap();
    let b = bins.bin_of(1e-6).unwrap();
    let (n, f) = (p.near_limits()[b] as f64, p.far_limits()[b] as f64);
    assert!(
        (n - near).abs() < 1e-4 && n >= near - 1e-6,
        "near {n} vs {near}"
    );
    assert!((f - far).abs() < 1e-4, "far {f} vs {far}");
    // and nothing behind the camera is in its footprint
    assert!(!p.covers(bins.bin_of(PI).unwrap()));
    assert!(!p.covers(bins.bin_of(PI / 2.0).unwrap()));
}

#[test]
fn a_right_turned_camera_sees_the_ground_to_the_right() {
    // yaw -90° = looking along -y (the robot's right): the image centre lands at (0, -0.75).
    let cal = CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, -90.0, 45.0, 0.0));
    let (x, y) = cal.model().pixel_to_ground(319.5, 239.5).unwrap();
    assert!(x.abs() < 1e-9 && (y + 0.75).abs() < 1e-9, "({x}, {y})");
    // image right (u > cx) is the camera's right: further along -x when looking along -y
    let (xr, _) = cal.model().pixel_to_ground(600.0, 239.5).unwrap();
    assert!(xr < 0.0);
}

fn calibrated_front() -> CameraCalibration {
    let intr = CameraCalibration::load_intrinsics_toml(
        &fixtures().join("calibration/dfk21af04_front.toml"),
    )
    .unwrap();
    CameraCalibration {
        intrinsics: intr,
        pose: Pose::from_degrees(0.3, 0.0, 0.75, 0.0, 45.0, 0.0),
    }
}

#[test]
fn distortion_round_trips_within_a_micro_pixel_on_a_grid() {
    let intr = calibrated_front().intrinsics;
    let mut worst: f64 = 0.0;
    let mut v = -0.5;
    while v <= 479.5 {
        let mut u = -0.5;
        while u <= 639.5 {
            // distort ∘ undistort on real pixels
            let (uu, vu) = intr.undistort_pixel(u, v).expect("undistortable pixel");
            let (ud, vd) = intr.distort_pixel(uu, vu);
            worst = worst.max((ud - u).hypot(vd - v));
            u += 16.0;
        }
        v += 16.0;
    }
    assert!(worst < 1e-6, "worst round trip {worst} px");
    // and the distortion is real (barrel: a corner moves inwards by tens of pixels when
    // distorted, i.e. outwards when undistorted)
    let (uu, _) = intr.undistort_pixel(-0.5, -0.5).unwrap();
    assert!(uu < -20.0, "undistorted corner at {uu}");
}

// ---------------------------------------------------------------------------------------
// (4) calibration files

#[test]
fn a_camera_info_yaml_and_its_toml_give_the_same_projection() {
    let dir = fixtures().join("calibration");
    let yaml = CameraCalibration::load_camera_info_yaml(&dir.join("dfk21af04_front.yaml")).unwrap();
    let toml = CameraCalibration::load_intrinsics_toml(&dir.join("dfk21af04_front.toml")).unwrap();
    assert_eq!(yaml, toml);
    assert_eq!((yaml.width, yaml.height), (640, 480));
    assert!((yaml.fx - 716.830442).abs() < 1e-12 && (yaml.k1 + 0.341207).abs() < 1e-12);

    // Through the config, as a rig file names them (paths relative to the config's directory).
    let pose = "[pose]\nx = 0.3\ny = -0.1\nz = 0.75\nyaw = -10.0\npitch = 45.0\nroll = 1.5\n";
    let from_yaml: CalibrationConfig =
        toml::from_str(&format!("camera-info = \"dfk21af04_front.yaml\"\n{pose}")).unwrap();
    let from_toml: CalibrationConfig = toml::from_str(&format!(
        "intrinsics-file = \"dfk21af04_front.toml\"\n{pose}"
    ))
    .unwrap();
    let a = from_yaml.resolve(&dir).unwrap().model();
    let b = from_toml.resolve(&dir).unwrap().model();
    let mut hits = 0;
    for v in (0..480).step_by(20) {
        for u in (0..640).step_by(20) {
            let (pa, pb) = (
                a.pixel_to_ground(u as f64, v as f64),
                b.pixel_to_ground(u as f64, v as f64),
            );
            assert_eq!(pa.is_some(), pb.is_some());
            if let (Some(pa), Some(pb)) = (pa, pb) {
                assert!((pa.0 - pb.0).abs() < 1e-12 && (pa.1 - pb.1).abs() < 1e-12);
                hits += 1;
            }
        }
    }
    assert!(hits > 500, "only {hits} pixels reached the ground");
}

#[test]
fn the_dfk_profile_file_in_hw_matches_the_built_in_profile() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let file =
        CameraCalibration::load_intrinsics_toml(&root.join("hw/profiles/dfk21af04.toml")).unwrap();
    let builtin = CameraCalibration::dfk21af04(Pose::default()).intrinsics;
    assert_eq!(file.width, builtin.width);
    assert_eq!(file.height, builtin.height);
    for (a, b) in [
        (file.fx, builtin.fx),
        (file.fy, builtin.fy),
        (file.cx, builtin.cx),
        (file.cy, builtin.cy),
        (file.k1, builtin.k1),
    ] {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
    let cfg: CalibrationConfig = toml::from_str(
        "profile = \"dfk21af04\"\n[pose]\nx = 0\ny = 0\nz = 0.75\nyaw = 0\npitch = 45\n",
    )
    .unwrap();
    assert_eq!(cfg.resolve(root).unwrap(), dfk_at_origin());
}

#[test]
fn bad_calibration_files_are_refused_naming_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let good =
        std::fs::read_to_string(fixtures().join("calibration/dfk21af04_front.yaml")).unwrap();

    let path = dir.path().join("fisheye.yaml");
    std::fs::write(&path, good.replace("plumb_bob", "equidistant")).unwrap();
    let msg = CameraCalibration::load_camera_info_yaml(&path)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("fisheye.yaml") && msg.contains("distortion_model"),
        "{msg}"
    );

    let path = dir.path().join("short.yaml");
    std::fs::write(
        &path,
        good.replace(
            "rows: 3\n  cols: 3\n  data: [716",
            "rows: 3\n  cols: 2\n  data: [716",
        ),
    )
    .unwrap();
    let msg = CameraCalibration::load_camera_info_yaml(&path)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("short.yaml") && msg.contains("camera_matrix"),
        "{msg}"
    );

    let path = dir.path().join("missing.yaml");
    let msg = CameraCalibration::load_camera_info_yaml(&path)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("missing.yaml"), "{msg}");

    let path = dir.path().join("zero_focal.toml");
    std::fs::write(
        &path,
        "[intrinsics]\nwidth = 640\nheight = 480\nfx = 0\nfy = 700\ncx = 320\ncy = 240\n",
    )
    .unwrap();
    let msg = CameraCalibration::load_intrinsics_toml(&path)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("zero_focal.toml") && msg.contains("fx"),
        "{msg}"
    );

    let path = dir.path().join("typo.toml");
    std::fs::write(
        &path,
        "[intrinsics]\nwidth = 640\nheight = 480\nfx = 700\nfy = 700\ncx = 320\ncy = 240\nkk1 = 0.1\n",
    )
    .unwrap();
    let msg = CameraCalibration::load_intrinsics_toml(&path)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("typo.toml") && msg.contains("kk1"), "{msg}");

    let two: CalibrationConfig = toml::from_str(
        "profile = \"dfk21af04\"\ncamera-info = \"x.yaml\"\n[pose]\nx = 0\ny = 0\nz = 0.75\nyaw = 0\npitch = 45\n",
    )
    .unwrap();
    let msg = two.resolve(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("exactly one"), "{msg}");
    assert!(toml::from_str::<CalibrationConfig>(
        "profile = \"dfk21af04\"\npitch = 45\n[pose]\nx = 0\ny = 0\nz = 0.75\nyaw = 0\npitch = 45\n"
    )
    .is_err());
}

/// A calibration file built to make the parser slow (brackets nested thousands deep, or just
/// big) is refused at once, naming the file; a real camera_info nests one deep.
#[test]
fn a_calibration_file_nested_deep_or_too_big_is_refused_before_parsing() {
    let dir = tempfile::tempdir().unwrap();
    let real =
        std::fs::read_to_string(fixtures().join("calibration/dfk21af04_front.yaml")).unwrap();
    let nested = dir.path().join("nested.yaml");
    let n = 15_000;
    std::fs::write(
        &nested,
        format!("image_width: {}{}\n{real}", "[".repeat(n), "]".repeat(n)),
    )
    .unwrap();
    let msg = CameraCalibration::load_camera_info_yaml(&nested)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("nested.yaml") && msg.contains("nested 15000 deep"),
        "{msg}"
    );
    // Brackets in quotes and comments do not count.
    let quoted = dir.path().join("quoted.yaml");
    let deep = "[".repeat(40);
    let named = real.replace(
        "camera_name: dfk21af04_front",
        &format!("camera_name: \"{deep}\" # {deep}"),
    );
    assert_ne!(named, real);
    std::fs::write(&quoted, format!("# {deep}\n{named}")).unwrap();
    CameraCalibration::load_camera_info_yaml(&quoted).unwrap();
    let big = dir.path().join("big.yaml");
    std::fs::write(&big, format!("{real}\n#{}\n", "x".repeat(70_000))).unwrap();
    let msg = CameraCalibration::load_camera_info_yaml(&big)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("big.yaml"), "{msg}");
}

// ---------------------------------------------------------------------------------------
// (3) six-camera fusion

/// Six DFKs on a 0.25 m radius ring, 60° apart, each looking outwards 45° down.
fn six_camera_rig() -> Vec<CameraCalibration> {
    (0..6)
        .map(|i| {
            let yaw = 60.0 * i as f64;
            let (s, c) = yaw.to_radians().sin_cos();
            CameraCalibration::dfk21af04(Pose::from_degrees(
                0.25 * c,
                0.25 * s,
                0.75,
                yaw,
                45.0,
                0.0,
            ))
        })
        .collect()
}

/// All grass except columns `cols` from row `top_row` up to the image top (an obstacle whose
/// lowest cells are in row `top_row`).
fn mask_with_obstacle(
    grid: &BlockGrid,
    cols: std::ops::Range<usize>,
    lowest_row: usize,
) -> Vec<bool> {
    let mut grass = vec![true; grid.len()];
    for r in 0..=lowest_row {
        for c in cols.clone() {
            grass[r * grid.cols + c] = false;
        }
    }
    grass
}

#[test]
fn six_cameras_fuse_obstacles_unknown_stale_sectors_and_view_limits() {
    let bins = BinSpec::default();
    let grid = full_grid();
    let rig = six_camera_rig();
    let projectors: Vec<GroundProjector> = rig
        .iter()
        .map(|c| GroundProjector::with_grid(c, grid, &bins).unwrap())
        .collect();
    // Obstacles in cameras 0 (front) and 2 (120°, rear left): columns 9..11 (x 288..352,
    // centred on the axis), lowest cell row 9 (bottom edge at y = 319.5). Camera 4 is stale.
    let masks: Vec<Vec<bool>> = (0..6)
        .map(|i| match i {
            0 | 2 => mask_with_obstacle(&grid, 9..11, 9),
            _ => vec![true; grid.len()],
        })
        .collect();
    let mut scans: Vec<PolarScan> = (0..6).map(|_| PolarScan::new(&bins)).collect();
    for ((p, m), s) in projectors.iter().zip(&masks).zip(scans.iter_mut()) {
        p.scan_mask(m, s);
    }
    let stale = 4;
    let inputs: Vec<Option<&PolarScan>> = scans
        .iter()
        .enumerate()
        .map(|(i, s)| (i != stale).then_some(s))
        .collect();
    let mut fused = PolarScan::new(&bins);
    fuse(&inputs, &mut fused);

    let at = |deg: f64| bins.bin_of(deg.to_radians()).unwrap();
    // Obstacle straight ahead of camera 0 and camera 2, at the contact edge's ground range:
    // 0.25 m ring + 0.75 / tan(45° + atan(80 / f)).
    let contact = 0.25 + 0.75 / (PI / 4.0 + (80.0 / F_DFK).atan()).tan();
    for deg in [0.0, 120.0] {
        let b = at(deg + 0.01);
        assert_eq!(fused.kinds[b], bin_kind::OBSTACLE, "bearing {deg}");
        assert!(
            (fused.ranges[b] as f64 - contact).abs() < 0.003,
            "bearing {deg}: {} vs {contact}",
            fused.ranges[b]
        );
    }
    // The stale camera's sector is UNKNOWN with NaN range, even though its projector covers it.
    let b = at(-120.0);
    assert!(projectors[stale].covers(b));
    assert_eq!(fused.kinds[b], bin_kind::UNKNOWN);
    assert!(fused.ranges[b].is_nan() && fused.near_limits[b].is_nan());
    // Between two cameras' footprints (48° field of view every 60°, seen from the robot origin
    // widened by the 0.25 m offset to ≈ ±31° at the near edge) a narrow gap stays unseen.
    for gap in [30.0, 90.0, 150.0, -150.0, -90.0, -30.0] {
        let b = at(gap + 0.01);
        assert!(projectors.iter().all(|p| !p.covers(b)), "gap at {gap}°");
        assert_eq!(fused.kinds[b], bin_kind::UNKNOWN);
    }
    // A fresh camera without obstacles: VIEW_LIMIT at the far edge, 0.25 + 1.509 m out.
    let far = 0.25 + 0.75 / (PI / 4.0 - (240.0 / F_DFK).atan()).tan();
    let b = at(60.01);
    assert_eq!(fused.kinds[b], bin_kind::VIEW_LIMIT);
    assert!(
        (fused.ranges[b] as f64 - far).abs() < 0.002,
        "{}",
        fused.ranges[b]
    );

    // Bin by bin: every bin is exactly what the per-camera footprints and obstacles imply.
    let obstacle_sector = |b: usize| {
        let deg = bins.centre(b).to_degrees();
        deg.abs() < 30.0 || (deg - 120.0).abs() < 30.0
    };
    let (mut n_obstacle, mut n_unknown_stale, mut n_outside, mut n_view) = (0, 0, 0, 0);
    for b in 0..bins.count {
        let fresh_cover = (0..6).any(|i| i != stale && projectors[i].covers(b));
        match fused.kinds[b] {
            bin_kind::OBSTACLE => {
                assert!(
                    obstacle_sector(b),
                    "obstacle at {:.2}°",
                    bins.centre(b).to_degrees()
                );
                n_obstacle += 1;
            }
            bin_kind::UNKNOWN => {
                assert!(!fresh_cover, "covered bin {b} is UNKNOWN");
                assert!(fused.ranges[b].is_nan());
                if projectors[stale].covers(b) {
                    n_unknown_stale += 1;
                } else {
                    n_outside += 1;
                }
            }
            bin_kind::VIEW_LIMIT => {
                assert!(fresh_cover);
                let want = (0..6)
                    .filter(|&i| i != stale && projectors[i].covers(b))
                    .map(|i| projectors[i].far_limits()[b])
                    .fold(f32::MIN, f32::max);
                assert_eq!(fused.ranges[b], want);
                n_view += 1;
            }
            k => panic!("bad kind {k}"),
        }
        if fresh_cover {
            assert_ne!(fused.kinds[b], bin_kind::UNKNOWN);
        }
    }
    // The obstacle is 64 px wide: atan(32/f) each side of the axis ≈ ±2.6° from the camera,
    // ≈ ±1.8° from the robot origin; so several bins per obstacle.
    assert!(n_obstacle >= 10, "{n_obstacle} obstacle bins");
    assert!(
        n_unknown_stale >= 60,
        "{n_unknown_stale} unknown bins in the stale sector"
    );
    assert!(
        n_outside >= 6 && n_view >= 400,
        "{n_outside} outside, {n_view} view-limit"
    );
}

#[test]
fn a_camera_with_no_fresh_data_leaves_every_bin_unknown() {
    let bins = BinSpec::default();
    let mut fused = PolarScan::new(&bins);
    fused.kinds.fill(bin_kind::VIEW_LIMIT);
    fuse(&[None, None], &mut fused);
    assert!(fused.kinds.iter().all(|&k| k == bin_kind::UNKNOWN));
    assert!(fused.ranges.iter().all(|r| r.is_nan()));
}

// ---------------------------------------------------------------------------------------
// (2) synthetic scene, full pipeline (real Segmenter with the thesis model)

use grassd::geometry::synth::{self, Obstacle, Scene};
use grassd::geometry::{ContactRow, ProjectorOptions};
use grassd::vision::{Model, Segmentation, Segmenter};

/// The reference rig's front camera (hw/rigs/six-dfk21af04.toml): 0.30 m ahead of the robot
/// origin, 0.75 m high, 45° down. Bearings and ranges below are from the robot origin.
fn rig_front() -> CameraCalibration {
    CameraCalibration::dfk21af04(Pose::from_degrees(0.30, 0.0, 0.75, 0.0, 45.0, 0.0))
}

fn synthetic_scene() -> Scene {
    Scene {
        seed: 7,
        obstacles: vec![
            // grey box, near face 0.90 m ahead of the robot origin (0.60 m from the camera)
            Obstacle::Box {
                x: 1.0,
                y: 0.0,
                size_x: 0.2,
                size_y: 0.12,
                height: 0.3,
                colour: [128, 128, 128],
            },
            // red post at -13°, 1.15 m from the origin (centre), radius 4 cm
            Obstacle::Cylinder {
                x: 1.15 * (-13f64).to_radians().cos(),
                y: 1.15 * (-13f64).to_radians().sin(),
                radius: 0.04,
                height: 0.4,
                colour: [190, 40, 35],
            },
        ],
        ..Scene::default()
    }
}

/// Renders the scene, segments it with the thesis model at `stride`, scans it.
fn synthetic_pipeline(stride: usize, contact: ContactRow) -> (BinSpec, PolarScan, GroundProjector) {
    let cal = rig_front();
    let img = synth::render(&cal, &synthetic_scene());
    let mut model = Model::thesis_default();
    model.stride = stride;
    let mut segmenter = Segmenter::new(&model, img.width, img.height).unwrap();
    let mut seg = Segmentation::new(segmenter.grid());
    segmenter.segment(img.view(), &mut seg).unwrap();
    let bins = BinSpec::default();
    let projector = GroundProjector::with_options(
        &cal,
        segmenter.grid(),
        &bins,
        ProjectorOptions {
            contact,
            ..ProjectorOptions::default()
        },
    )
    .unwrap();
    let mut scan = PolarScan::new(&bins);
    projector.scan(&seg, &mut scan);
    (bins, scan, projector)
}

/// The contiguous run of OBSTACLE bins containing (or next to) bin `b`: (first, last).
fn obstacle_run(scan: &PolarScan, b: usize) -> Option<(usize, usize)> {
    let n = scan.len();
    let is_obstacle = |i: usize| scan.kinds[i % n] == bin_kind::OBSTACLE;
    let start = (b.saturating_sub(2)..=b + 2).find(|&i| is_obstacle(i))?;
    let (mut lo, mut hi) = (start, start);
    while lo > 0 && is_obstacle(lo - 1) {
        lo -= 1;
    }
    while is_obstacle(hi + 1) {
        hi += 1;
    }
    Some((lo, hi))
}

struct Recovered {
    bearing_error_bins: f64,
    range_error_m: f64,
    truth_m: f64,
}

fn recover(scan: &PolarScan, bins: &BinSpec, ob: &Obstacle) -> Recovered {
    let truth_bearing = ob.bearing((0.0, 0.0));
    let b = bins.bin_of(truth_bearing).unwrap();
    let (lo, hi) = obstacle_run(scan, b).expect("no obstacle near the true bearing");
    // recovered bearing: the centre of the obstacle run; recovered range: the run's nearest
    let centre = (bins.start(lo) + bins.start(hi + 1)) / 2.0;
    let range = (lo..=hi)
        .map(|i| scan.ranges[i])
        .fold(f32::INFINITY, f32::min) as f64;
    let truth = ob.nearest_ground_range((0.0, 0.0));
    Recovered {
        bearing_error_bins: (centre - truth_bearing) / bins.increment as f64,
        range_error_m: range - truth,
        truth_m: truth,
    }
}

#[test]
fn a_synthetic_obstacle_is_recovered_within_a_bin_and_3_cm_through_the_real_classifier() {
    // Overlapping 31x31 thesis blocks every 8 px, contact at the lowest non-grass block's
    // middle row (see ContactRow::BlockCentre for why that is the unbiased estimate).
    let (bins, scan, _) = synthetic_pipeline(8, ContactRow::BlockCentre);
    for ob in &synthetic_scene().obstacles {
        let r = recover(&scan, &bins, ob);
        let tolerance = (0.03f64).max(0.02 * r.truth_m);
        println!(
            "{ob:?}: truth {:.3} m, range error {:+.4} m, bearing error {:+.2} bins",
            r.truth_m, r.range_error_m, r.bearing_error_bins
        );
        assert!(
            r.range_error_m.abs() <= tolerance,
            "range error {} m",
            r.range_error_m
        );
        // (1e-3 of slack: the f32 bin increment makes a whole-bin error read 1.00001)
        assert!(
            r.bearing_error_bins.abs() <= 1.0 + 1e-3,
            "bearing error {} bins",
            r.bearing_error_bins
        );
    }
    // Outside the obstacles' bearings the camera sees grass to its far edge.
    let b = bins.bin_of(12f64.to_radians()).unwrap();
    assert_eq!(scan.kinds[b], bin_kind::VIEW_LIMIT);
}

#[test]
fn the_bottom_edge_contact_is_nearer_than_the_truth_by_at_most_a_block() {
    // The contract's contact row: conservative. Bound: one block height of ground at the
    // obstacle (31 px at the local ground length per pixel row) plus one stride of
    // quantisation; never farther than the truth by more than the classifier's jitter (1 cm).
    let (bins, scan, _) = synthetic_pipeline(8, ContactRow::BottomEdge);
    let cam = rig_front().model();
    for ob in &synthetic_scene().obstacles {
        let r = recover(&scan, &bins, ob);
        // ground length of the 31 + 8 pixel rows just below the true contact
        let bearing = ob.bearing((0.0, 0.0));
        let contact = grassd::geometry::camera::ray_to_ground(
            cam.position,
            nalgebra::Point3::new(r.truth_m * bearing.cos(), r.truth_m * bearing.sin(), 0.0)
                - cam.position,
        )
        .unwrap();
        let (_, v) = cam
            .project(nalgebra::Point3::new(contact.0, contact.1, 0.0))
            .unwrap();
        let (u, _) = cam
            .project(nalgebra::Point3::new(contact.0, contact.1, 0.0))
            .unwrap();
        let lower = cam.pixel_to_ground(u, v + 39.0).unwrap();
        let bound = r.truth_m - lower.0.hypot(lower.1);
        println!(
            "{ob:?}: bottom-edge range error {:+.4} m (bound -{bound:.4} m)",
            r.range_error_m
        );
        assert!(
            r.range_error_m <= 0.01,
            "farther than the truth: {}",
            r.range_error_m
        );
        assert!(
            r.range_error_m >= -bound,
            "{} beyond -{bound}",
            r.range_error_m
        );
        assert!(
            r.bearing_error_bins.abs() <= 1.0 + 1e-3,
            "{}",
            r.bearing_error_bins
        );
    }
}

// ---------------------------------------------------------------------------------------
// (5) the polar plot

#[test]
fn the_polar_plot_png_shows_mower_footprint_obstacle_and_unknown_sectors() {
    use grassd::geometry::plot::{self, PLOT_SIZE};
    let (bins, scan, projector) = synthetic_pipeline(8, ContactRow::BlockCentre);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("freespace.png");
    grassd::geometry::render_polar_png(&path, &bins, &scan, &[&projector]).unwrap();
    let img = image::open(&path).unwrap().into_rgb8();
    assert_eq!(img.dimensions(), (PLOT_SIZE, PLOT_SIZE));
    let radius = plot::plot_radius_m(&scan, &[&projector]);
    let px = |x: f64, y: f64| {
        let (u, v) = plot::plot_pixel(x, y, radius);
        img.get_pixel(u as u32, v as u32).0
    };
    assert_eq!(px(0.0, 0.0), plot::COLOUR_MOWER);
    // behind the mower: no camera, UNKNOWN
    assert_eq!(px(-0.9, 0.05), plot::COLOUR_UNKNOWN);
    // between the camera's near limit and the box: free ground
    assert_eq!(px(0.8, 0.01), plot::COLOUR_FREE);
    // just beyond the box's recovered range: the obstacle mark
    let b = bins.bin_of(0.002).unwrap();
    let r = scan.ranges[b] as f64 + 1.5 * radius / (PLOT_SIZE as f64 / 2.0);
    assert_eq!(
        px(r * 0.002f64.cos(), r * 0.002f64.sin()),
        plot::COLOUR_OBSTACLE
    );
    // behind the box, inside the camera's footprint, not known free
    assert_eq!(px(1.3, 0.011), plot::COLOUR_FOOTPRINT);
    // the camera itself
    assert_eq!(px(0.30, 0.0), plot::COLOUR_CAMERA);
}

#[test]
fn grassd_freespace_renders_the_plot_of_a_replay_frame_and_prints_where() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fs.png");
    let replay = fixtures().join("replay/weed00.jpg");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
        .args(["freespace", "--image"])
        .arg(&replay)
        .args(["--image", "-", "--down", "rear", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains(&format!("wrote {}", out.display())),
        "{stdout}"
    );
    assert!(stdout.contains("camera front: ") && stdout.contains("camera rear: no fresh data"));
    let img = image::open(&out).unwrap().into_rgb8();
    assert_eq!(img.dimensions(), (800, 800));
    // only the front camera has data: the rear half of the plot is unknown
    let c = 400;
    assert_eq!(
        img.get_pixel(c + 5, 790).0,
        grassd::geometry::plot::COLOUR_UNKNOWN
    );
}

/// `--mask` reads training's mask format: "ignore" (128) is not verified grass, so a mask of
/// it frees nothing, exactly like one of obstacles (it used to be grass: mean above 127).
#[test]
fn grassd_freespace_counts_an_ignore_mask_as_not_grass_and_refuses_other_values() {
    let dir = tempfile::tempdir().unwrap();
    let fused = |value: u8| {
        let path = dir.path().join(format!("mask{value}.png"));
        let mask = grassd::frame::GrayImage {
            width: 640,
            height: 480,
            data: vec![value; 640 * 480],
        };
        grassd::frame::save_gray_png(&path, &mask).unwrap();
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args(["freespace", "--mask"])
            .arg(&path)
            .arg("-o")
            .arg(dir.path().join("fs.png"))
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
        let line = stdout
            .lines()
            .find(|l| l.starts_with("fused: "))
            .map(str::to_owned);
        (run.status.code(), line, stderr)
    };
    let (code, grass, err) = fused(255);
    assert_eq!(code, Some(0), "{err}");
    let grass = grass.unwrap();
    assert!(!grass.contains(" 0 view-limit"), "{grass}");
    let (_, obstacle, _) = fused(0);
    let (code, ignore, err) = fused(128);
    assert_eq!(code, Some(0), "{err}");
    let ignore = ignore.unwrap();
    assert!(ignore.contains(" 0 view-limit"), "{ignore}");
    assert_eq!(Some(ignore), obstacle);
    let (code, _, err) = fused(77);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("mask77.png") && err.contains("is 77"), "{err}");
}

#[test]
fn grassd_freespace_exits_2_on_a_missing_image_an_unknown_camera_or_an_output_it_cannot_write() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("never-written.png");
    let jpg = dir.path().join("freespace.jpg");
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"").unwrap();
    let (png, jpg, file) = (
        png.to_str().unwrap(),
        jpg.to_str().unwrap(),
        file.to_str().unwrap(),
    );
    for (args, says) in [
        (
            vec!["freespace", "--image", "/nonexistent/frame.png", "-o", png],
            "frame.png",
        ),
        (
            vec!["freespace", "--down", "no-such-camera", "-o", png],
            "no-such-camera",
        ),
        // Refused before the work: the picture is a PNG, and frames go into a folder.
        (
            vec!["freespace", "--synthetic", "-o", jpg],
            "must end in .png",
        ),
        (
            vec!["freespace", "--synthetic", "-o", png, "--save-frames", file],
            "is a file, not a folder",
        ),
    ] {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    assert!(!Path::new(jpg).exists() && !Path::new(png).exists());
}

/// `freespace --config` reads the config with the daemon's own code: what `check-config` and
/// `run` refuse is refused here too, naming the line and key, and the config's `model` is the
/// model used (before, a private reader took only the calibrations and bins: it accepted a
/// queue depth of 0 and ignored the model key).
#[test]
fn grassd_freespace_reads_its_config_as_check_config_does_model_included() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = std::fs::read_to_string(root.join("hw/rigs/six-dfk21af04.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let broken_model = dir.path().join("broken-model.json");
    std::fs::write(&broken_model, "{\"format\": ").unwrap();
    let run_with = |name: &str, text: String, extra: &[&str]| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args(["freespace", "--synthetic", "--config"])
            .arg(&path)
            .args(extra)
            .arg("-o")
            .arg(dir.path().join("out.png"))
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let run = |name: &str, text: String| run_with(name, text, &[]);
    let (code, err) = run("good.toml", rig.clone());
    assert_eq!(code, Some(0), "{err}");
    let (code, err) = run(
        "queue.toml",
        rig.replacen("queue-depth = 2", "queue-depth = 0", 1),
    );
    assert_eq!(code, Some(2), "{err}");
    let line = 1 + rig
        .lines()
        .position(|l| l.starts_with("queue-depth = 2"))
        .expect("the rig's queue-depth line");
    assert!(
        err.contains(&format!("queue.toml:{line}: queue-depth")),
        "{err}"
    );
    let (code, err) = run(
        "model.toml",
        rig.replacen(
            "workers = 0",
            &format!(
                "model = {:?}\nworkers = 0",
                broken_model.display().to_string()
            ),
            1,
        ),
    );
    assert_eq!(code, Some(2), "{err}");
    // The model line takes the place of `workers = 0`, which moves down one.
    let line = 1 + rig
        .lines()
        .position(|l| l.starts_with("workers = 0"))
        .expect("the rig's workers line");
    assert!(
        err.contains(&format!("model.toml:{line}: model: model file")),
        "{err}"
    );
    assert!(err.contains("broken-model.json"), "{err}");
    // --model takes the config model's place: the broken one is not read, and the one given
    // is checked against every camera.
    let with_model = rig.replacen(
        "workers = 0",
        &format!(
            "model = {:?}\nworkers = 0",
            broken_model.display().to_string()
        ),
        1,
    );
    let default = root.join("fixtures/models/default.json");
    let (code, err) = run_with(
        "model2.toml",
        with_model.clone(),
        &["--model", default.to_str().unwrap()],
    );
    assert_eq!(code, Some(0), "{err}");
    let too_big = dir.path().join("block-700.json");
    let mut model = grassd::vision::Model::thesis_default();
    model.block = 700; // larger than the rig's 640x480 frames
    std::fs::write(&too_big, model.to_json_string()).unwrap();
    let (code, err) = run_with(
        "model3.toml",
        with_model,
        &["--model", too_big.to_str().unwrap()],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("model3.toml") && !err.contains("broken-model"),
        "{err}"
    );
}

#[test]
fn the_built_in_reference_rig_matches_the_rig_file_in_hw() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("hw/rigs/six-dfk21af04.toml")).unwrap();
    let doc: toml::Table = toml::from_str(&text).unwrap();
    let cams = doc["camera"].as_array().unwrap();
    let rig = grassd::geometry::reference_rig();
    assert_eq!(cams.len(), rig.len());
    for (cam, (id, cal)) in cams.iter().zip(&rig) {
        assert_eq!(cam["id"].as_str().unwrap(), *id);
        let cfg: CalibrationConfig = cam["calibration"].clone().try_into().unwrap();
        let file = cfg.resolve(root).unwrap();
        assert_eq!(file.intrinsics, cal.intrinsics);
        for (a, b) in [
            (file.pose.x, cal.pose.x),
            (file.pose.y, cal.pose.y),
            (file.pose.z, cal.pose.z),
            (file.pose.yaw, cal.pose.yaw),
            (file.pose.pitch, cal.pose.pitch),
            (file.pose.roll, cal.pose.roll),
        ] {
            assert!((a - b).abs() < 1e-12, "{id}: {a} vs {b}");
        }
    }
}
