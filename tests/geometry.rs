//! Geometry integration tests: the camera model against trigonometry, calibration files,
//! per-camera projection and six-camera fusion, the synthetic scene end to end, the plot.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use grassd::geometry::{
    fuse, BinSpec, CalibrationConfig, CameraCalibration, GridGeometry, GroundProjector, PolarScan,
    Pose,
};
use grassd::msg::bin_kind;

const F_DFK: f64 = 4.0 / 0.0056;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn dfk_at_origin() -> CameraCalibration {
    CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0))
}

fn full_grid() -> GridGeometry {
    GridGeometry::new(640, 480, 32, 32).unwrap()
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
    grid: &GridGeometry,
    cols: std::ops::Range<usize>,
    lowest_row: usize,
) -> Vec<bool> {
    let mut grass = vec![true; grid.cells()];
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
            _ => vec![true; grid.cells()],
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
