//! Config tests: every kind of bad config gives a `ConfigError` whose message names the file,
//! the line and the key, and a good config resolves. Also the `grassd check-config` command
//! on files (exit code 2 on bad input, the resolved config printed on good input).

use std::path::{Path, PathBuf};
use std::process::Command;

use grassd::config::{Config, ConfigError, ConfigErrorKind, LoadOptions};

const FILE: &str = "/etc/grassd/test.toml";

/// A valid one-camera config; tests break one thing in it.
fn good() -> String {
    r#"workers = 2
model = "builtin:thesis"

[freespace]
bins = 720

[[camera]]
id = "front"
timeout-ms = 100
[camera.source]
backend = "replay"
dir = "/tmp"
[camera.calibration]
profile = "dfk21af04"
pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }
"#
    .to_string()
}

fn parse(text: &str) -> Result<Config, ConfigError> {
    Config::from_toml_str(text, Path::new(FILE))
}

/// The first line, not a comment, that contains `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle) && !l.trim_start().starts_with('#'))
        .expect("needle in text")
        + 1
}

/// Asserts the error and its message name file, line and key.
fn assert_names(err: &ConfigError, line: usize, key: &str) {
    let msg = err.to_string();
    assert_eq!(err.file, PathBuf::from(FILE), "{msg}");
    assert_eq!(err.line, Some(line), "{msg}");
    assert_eq!(err.key, key, "{msg}");
    assert!(
        msg.starts_with(&format!("{FILE}:{line}: {key}: ")),
        "message does not lead with file:line: key: {msg}"
    );
}

#[test]
fn the_good_config_resolves() {
    let cfg = parse(&good()).expect("good config");
    assert_eq!(cfg.cameras.len(), 1);
    assert_eq!(cfg.cameras[0].id, "front");
    assert_eq!(cfg.cameras[0].timeout.as_millis(), 100);
    assert_eq!(cfg.workers, 2);
    assert_eq!(cfg.freespace.bins, 720);
}

/// TOML's dotted keys are the same tables as `[camera.source]` sections: `source.backend =
/// "replay"` under `[[camera]]` resolves to the same config, and a wrong value in one is named
/// by its dotted key and line. (toml 0.8's span tracking refused them with "expected a
/// borrowed string".)
#[test]
fn dotted_keys_are_the_same_config_as_sections() {
    // Laid out so that every key sits on the line it has in `good()`.
    let dotted = r#"workers = 2
model = "builtin:thesis"

freespace.bins = 720


[[camera]]
id = "front"
timeout-ms = 100
source.backend = "replay"
source.dir = "/tmp"

calibration.profile = "dfk21af04"
calibration.pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }
"#;
    let a = parse(&good()).expect("good config");
    let b = parse(dotted).expect("the same config with dotted keys");
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    let bad = dotted.replace(
        "source.dir = \"/tmp\"",
        "source.dir = \"/tmp\"\nsource.fps = \"ten\"",
    );
    let err = parse(&bad).expect_err("fps = \"ten\"");
    assert_names(&err, line_of(&bad, "source.fps"), "camera[0].source.fps");
    assert!(err.to_string().contains("expected f64"), "{err}");
}

/// Errors inside dotted tables and beside comments: the key named is the table's or the
/// offending key's, never a dotted sibling (`source.dir.backend`), a commented-out line or a
/// same-named key of another table (cases from a review's probe of 3000 mutated configs).
#[test]
fn errors_in_dotted_tables_and_beside_comments_name_their_own_line_and_key() {
    let dotted = "[[camera]]\nid = \"front\"\nsource.dir = \"/tmp\"\nsource.fps = 3\ncalibration.profile = \"dfk21af04\"\ncalibration.pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }\n";
    let with_backend = dotted.replace("source.dir", "source.backend = \"replay\"\nsource.dir");
    let sectioned = good();
    let cases: Vec<(String, &str, &str)> = vec![
        // A missing key is named in its table, at the table's first line.
        (dotted.to_owned(), "source.dir", "camera[0].source.backend"),
        (
            with_backend.replace(
                "calibration.pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }\n",
                "",
            ),
            "calibration.profile",
            "camera[0].calibration.pose",
        ),
        // `source.profile`, not the earlier `calibration.profile`.
        (
            format!("{with_backend}source.profile = \"x\"\n"),
            "source.profile",
            "camera[0].source.profile",
        ),
        // A commented-out line with the same key is not the one.
        (
            sectioned.replace(
                "dir = \"/tmp\"",
                "dir = \"/tmp\"\n# fps = 30\nfps = \"ten\"",
            ),
            "fps = \"ten\"",
            "camera[0].source.fps",
        ),
        (
            sectioned.replace(
                "backend = \"replay\"",
                "# was backend = \"v4l\"\nbackend = \"v4l\"",
            ),
            "backend = \"v4l\"",
            "camera[0].source.backend",
        ),
        (
            sectioned.replace(
                "[freespace]",
                "[publish]\n# max-subscribers = 4\nmax-subscribers = 0\n\n[freespace]",
            ),
            "max-subscribers = 0",
            "publish.max-subscribers",
        ),
        (
            with_backend.replace("source.backend = \"replay\"", "source.backend = 3"),
            "source.backend",
            "camera[0].source.backend",
        ),
        // A fault's bad kind in a `[[camera.source.faults]]` table, numbered in its camera.
        (
            sectioned.replace(
                "[camera.calibration]",
                "[[camera.source.faults]]\nat-frame = 1\nkind = \"stal\"\n[camera.calibration]",
            ),
            "kind = \"stal\"",
            "camera[0].source.faults[0].kind",
        ),
        // A bad value in the second of two fault tables: that one, numbered.
        (
            sectioned.replace(
                "[camera.calibration]",
                "[[camera.source.faults]]\nat-frame = 1\nkind = \"corrupt\"\n[[camera.source.faults]]\nat-frame = \"x\"\nkind = \"corrupt\"\n[camera.calibration]",
            ),
            "at-frame = \"x\"",
            "camera[0].source.faults[1].at-frame",
        ),
        // A written initial backoff above the default maximum: at the key that is written.
        (
            sectioned.replace(
                "[freespace]",
                "[fail-safe]\nreopen-backoff-initial-ms = 9000\n\n[freespace]",
            ),
            "reopen-backoff-initial-ms",
            "fail-safe.reopen-backoff-initial-ms",
        ),
        // Quoted keys in nested inline tables.
        (
            with_backend
                .replace("calibration.profile = \"dfk21af04\"\n", "")
                .replace(
                    "calibration.pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }",
                    "calibration = { \"profile\" = \"dfk21af04\", \"pose\" = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = \"a\", roll = 0.0 } }",
                ),
            "\"pose\"",
            "camera[0].calibration.pose.pitch",
        ),
        // Inside an inline table: the inner key.
        (
            sectioned.replace("[freespace]\nbins = 720", "freespace = { bins = 720, binz = 3 }"),
            "binz",
            "freespace.binz",
        ),
    ];
    for (text, line, key) in cases {
        let err = parse(&text).expect_err(&text);
        assert_names(&err, line_of(&text, line), key);
    }
}

#[test]
fn an_unknown_top_level_key_names_file_line_and_key() {
    let text = good().replace("workers = 2", "workers = 2\nwrokers = 3");
    let err = parse(&text).unwrap_err();
    assert_names(&err, 2, "wrokers");
    assert!(err.to_string().contains("unknown field"), "{err}");
}

/// A quoted key may hold any character: one with a stray right-to-left mark is named as
/// itself, not as the key on the line before.
#[test]
fn an_unknown_quoted_key_with_any_character_names_itself() {
    let text = good().replace("workers = 2", "workers = 2\n\"w\u{f6}rkers\u{202e}\" = 3");
    let err = parse(&text).unwrap_err();
    assert_names(&err, 2, "w\u{f6}rkers\u{202e}");
}

#[test]
fn an_unknown_key_inside_a_camera_names_the_camera_element() {
    let text = good().replace("timeout-ms = 100", "timeout-ms = 100\nfps = 30");
    let err = parse(&text).unwrap_err();
    assert_names(&err, line_of(&text, "fps = 30"), "camera[0].fps");
}

#[test]
fn a_wrong_type_names_file_line_and_key() {
    let text = good().replace("bins = 720", "bins = \"many\"");
    let err = parse(&text).unwrap_err();
    assert_names(&err, line_of(&text, "bins ="), "freespace.bins");
    assert!(err.to_string().contains("invalid type"), "{err}");
}

#[test]
fn a_date_where_a_number_belongs_is_called_a_date_not_a_map() {
    let text = good().replace("workers = 2", "workers = 1979-05-27T07:32:00Z");
    let err = parse(&text).unwrap_err();
    assert_names(&err, line_of(&text, "workers ="), "workers");
    assert!(err.to_string().contains("invalid type: date/time"), "{err}");
}

#[test]
fn a_wrong_type_inside_an_inline_table_names_the_inner_key() {
    let text = good().replace("timeout-ms = 100", "timeout-ms = \"soon\"");
    let err = parse(&text).unwrap_err();
    assert_names(&err, line_of(&text, "timeout-ms"), "camera[0].timeout-ms");
}

#[test]
fn a_duplicate_camera_id_names_the_second_one_and_the_first_line() {
    let mut text = good();
    text.push_str("\n[[camera]]\nid = \"front\"\n[camera.source]\nbackend = \"replay\"\ndir = \"/tmp\"\n[camera.calibration]\nprofile = \"dfk21af04\"\npose = { x = 0.0, y = 0.0, z = 0.75, yaw = 180.0, pitch = 45.0 }\n");
    let err = parse(&text).unwrap_err();
    let second = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.contains("id = \"front\""))
        .nth(1)
        .unwrap()
        .0
        + 1;
    assert_names(&err, second, "camera[1].id");
    assert!(
        matches!(err.kind, ConfigErrorKind::DuplicateCameraId { first_line, .. } if first_line == line_of(&text, "id = \"front\"")),
        "{err}"
    );
}

#[test]
fn a_camera_without_calibration_names_its_calibration_key() {
    let text = good();
    let cut = text.find("[camera.calibration]").unwrap();
    let text = text[..cut].to_string();
    let err = parse(&text).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "id = \"front\""),
        "camera[0].calibration",
    );
    assert!(
        matches!(err.kind, ConfigErrorKind::MissingCalibration { .. }),
        "{err}"
    );
}

#[test]
fn a_calibration_for_another_image_size_than_the_camera_delivers_names_the_camera_and_both_sizes() {
    let text = good().replace(
        "id = \"front\"\n",
        "id = \"front\"\nwidth = 320\nheight = 240\n",
    );
    let err = parse(&text).unwrap_err();
    let msg = err.to_string();
    assert_eq!(
        err.line,
        Some(line_of(&text, "[camera.calibration]")),
        "{msg}"
    );
    assert!(
        matches!(&err.kind, ConfigErrorKind::BadCalibration { camera, .. } if camera == "front"),
        "{msg}"
    );
    assert!(
        msg.contains("for 640x480 images, the camera delivers 320x240"),
        "{msg}"
    );
}

#[test]
fn a_backend_that_is_not_built_names_the_backend_key() {
    let text = good().replace(
        "backend = \"replay\"\ndir = \"/tmp\"",
        "backend = \"dc1394\"\nguid = \"0x1\"",
    );
    // CI builds every backend; pretend this one is missing (the check is the same).
    let opts = LoadOptions {
        pretend_not_built: vec!["dc1394".into()],
        ..Default::default()
    };
    let err = Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "backend ="),
        "camera[0].source.backend",
    );
    assert!(err.to_string().contains("not built"), "{err}");
}

#[test]
fn settings_a_backend_refuses_whatever_the_device_are_refused_at_load_naming_line_and_key() {
    // What `run` would only find at the camera's open (exit 2 there too), found by loading,
    // so `check-config` refuses it as well.
    let opts = LoadOptions {
        cameras_not_opened: true,
        ..Default::default()
    };
    let source = "backend = \"replay\"\ndir = \"/tmp\"";
    let cases = [
        (
            "backend = \"aravis\"\ndevice = \"192.168.1.20\"\npixel-format = \"bayer_rg8\"",
            "pixel-format =",
            "camera[0].source.pixel-format",
            "\"bayer_rg8\" is not one of Mono8,",
        ),
        (
            "backend = \"v4l2\"\ndevice = \"/dev/video0\"\npixel-format = \"H264\"",
            "pixel-format =",
            "camera[0].source.pixel-format",
            "\"H264\" is not one of YUYV,",
        ),
        (
            "backend = \"dc1394\"\nguid = \"zz\"",
            "guid =",
            "camera[0].source.guid",
            "not a 64-bit GUID",
        ),
        (
            "backend = \"dc1394\"\nguid = \"0x1\"\nframe-rate = 60",
            "frame-rate =",
            "camera[0].source.frame-rate",
            "runs at 15 or 30",
        ),
        // Numbers a backend clamped, or handed to the driver as NaN, without a word.
        (
            "backend = \"v4l2\"\ndevice = \"/dev/video0\"\npixel-format = \"YUYV\"\nfps = nan",
            "fps =",
            "camera[0].source.fps",
            "NaN is not in 1..=1000",
        ),
        (
            "backend = \"v4l2\"\ndevice = \"/dev/video0\"\npixel-format = \"YUYV\"\nbuffers = 0",
            "buffers =",
            "camera[0].source.buffers",
            "0 is not in 2..=32",
        ),
        (
            "backend = \"aravis\"\ndevice = \"x\"\npixel-format = \"Mono8\"\npacket-size = 10",
            "packet-size =",
            "camera[0].source.packet-size",
            "10 is not in 576..=65535",
        ),
        (
            "backend = \"dc1394\"\nguid = \"0x1\"\ndma-buffers = 1000",
            "dma-buffers =",
            "camera[0].source.dma-buffers",
            "1000 is not in 2..=64",
        ),
        // No device: the backend would try to open "" at every retry.
        (
            "backend = \"v4l2\"\ndevice = \"\"\npixel-format = \"YUYV\"",
            "device =",
            "camera[0].source.device",
            "must not be empty",
        ),
        (
            "backend = \"aravis\"\ndevice = \" \"\npixel-format = \"Mono8\"",
            "device =",
            "camera[0].source.device",
            "must not be empty",
        ),
    ];
    for (backend, line, key, reason) in cases {
        let text = good().replace(source, backend);
        let err = Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap_err();
        assert_names(&err, line_of(&text, line), key);
        assert!(err.to_string().contains(reason), "{err}");
    }
    // The IIDC backend's one size: named at the camera's width.
    let text = good()
        .replace(source, "backend = \"dc1394\"\nguid = \"0x1\"")
        .replace(
            "id = \"front\"",
            "id = \"front\"\nwidth = 320\nheight = 240",
        );
    let err = Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap_err();
    assert_names(&err, line_of(&text, "width ="), "camera[0].width");
    assert!(err.to_string().contains("640x480 YUV422 only"), "{err}");
    // ... at the one of the two that is wrong.
    let text = text.replace("width = 320", "width = 640");
    let err = Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap_err();
    assert_names(&err, line_of(&text, "height ="), "camera[0].height");
    // and the settings that pass.
    for ok in [
        "backend = \"aravis\"\ndevice = \"192.168.1.20\"\npixel-format = \"BayerRG8\"",
        "backend = \"v4l2\"\ndevice = \"/dev/video0\"\npixel-format = \"yuyv\"",
        "backend = \"dc1394\"\nguid = \"0x000a47011234abcd\"\nframe-rate = 15",
    ] {
        let text = good().replace(source, ok);
        Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap();
    }
}

/// Two cameras that open one device: the second open would fail (or take the first's
/// stream) and its sector would stay UNKNOWN for good. Refused at load, naming the second
/// camera's device key and the first camera; a GUID is compared by value, a V4L2 path through
/// its links. Two cameras may replay one folder.
#[test]
fn two_cameras_that_open_one_device_are_refused_naming_both() {
    let opts = LoadOptions {
        cameras_not_opened: true,
        ..Default::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("video7");
    std::fs::write(&video, b"").unwrap();
    let link = dir.path().join("by-id-camera");
    std::os::unix::fs::symlink(&video, &link).unwrap();
    let source = "backend = \"replay\"\ndir = \"/tmp\"";
    let v4l2 = |p: &Path| {
        format!(
            "backend = \"v4l2\"\ndevice = \"{}\"\npixel-format = \"YUYV\"",
            p.display()
        )
    };
    let second = |src: &str| {
        format!("\n[[camera]]\nid = \"rear\"\n[camera.source]\n{src}\n[camera.calibration]\nprofile = \"dfk21af04\"\npose = {{ x = 0.0, y = 0.0, z = 0.75, yaw = 180.0, pitch = 45.0 }}\n")
    };
    let cases = [
        (
            "backend = \"dc1394\"\nguid = \"0x1\"".to_string(),
            "backend = \"dc1394\"\nguid = \"1\"".to_string(),
            "guid",
            "FireWire GUID 0x0000000000000001 is already camera \"front\"'s",
        ),
        (
            v4l2(&video),
            v4l2(&link),
            "device",
            "is already camera \"front\"'s",
        ),
        (
            "backend = \"aravis\"\ndevice = \"192.168.1.20\"\npixel-format = \"Mono8\"".to_string(),
            "backend = \"aravis\"\ndevice = \"192.168.1.20\"\npixel-format = \"Mono8\"".to_string(),
            "device",
            "Aravis device \"192.168.1.20\" is already camera \"front\"'s",
        ),
    ];
    for (first, again, key, reason) in cases {
        let mut text = good().replace(source, &first);
        text.push_str(&second(&again));
        let err = Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap_err();
        assert_eq!(err.key, format!("camera[1].source.{key}"), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains(reason)
                && msg.contains("camera \"rear\"")
                && msg.contains(&format!("(line {})", line_of(&text, "[camera.source]"))),
            "{msg}"
        );
    }
    // Distinct devices, and one folder replayed twice, load.
    let mut text = good().replace(source, "backend = \"dc1394\"\nguid = \"0x1\"");
    text.push_str(&second("backend = \"dc1394\"\nguid = \"0x2\""));
    Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap();
    let mut text = good();
    text.push_str(&second(source));
    Config::from_toml_str_with(&text, Path::new(FILE), &opts).unwrap();
}

#[test]
fn a_frame_too_small_for_the_model_is_the_cameras_error_not_the_models() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let text = good()
        .replace("builtin:thesis", "models/default.json")
        .replace("id = \"front\"", "id = \"front\"\nwidth = 40\nheight = 40")
        .replace(
            "profile = \"dfk21af04\"",
            "intrinsics = { width = 40, height = 40, fx = 40.0, fy = 40.0, cx = 20.0, cy = 20.0 }",
        );
    let err = Config::from_toml_str(&text, &fixtures.join("rig.toml")).unwrap_err();
    assert_eq!(err.key, "camera[0].id", "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("the 40x40 frame holds only 1 block(s) of 31 px")
            && !msg.contains("with model"),
        "{msg}"
    );
}

#[test]
fn an_unknown_backend_names_the_backend_key() {
    let text = good().replace("backend = \"replay\"", "backend = \"gopro\"");
    let err = parse(&text).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "backend ="),
        "camera[0].source.backend",
    );
}

#[test]
fn an_unreadable_model_names_the_model_key_and_the_file() {
    let text = good().replace(
        "model = \"builtin:thesis\"",
        "model = \"no-such-model.toml\"",
    );
    let err = parse(&text).unwrap_err();
    assert_names(&err, 2, "model");
    let msg = err.to_string();
    assert!(
        msg.contains("/etc/grassd/no-such-model.toml"),
        "model path resolved against the config folder: {msg}"
    );
    assert!(
        matches!(err.kind, ConfigErrorKind::UnreadableModel { .. }),
        "{msg}"
    );
    // A built-in name that does not exist is not looked for as a file.
    let text = good().replace("builtin:thesis", "builtin:nope");
    let err = parse(&text).unwrap_err();
    assert_names(&err, 2, "model");
    assert!(
        err.to_string().ends_with(
            "no built-in model is called \"builtin:nope\" (built in: \"builtin:thesis\")"
        ),
        "{err}"
    );
}

/// A camera's own `model` (relative to the config, like the top-level one) is loaded for that
/// camera alone and printed with it; the others keep the config's model.
#[test]
fn check_config_prints_the_fail_safe_camera_timeout_beside_each_cameras_own() {
    // front keeps its own 100 ms; rear takes [fail-safe] camera-timeout-ms.
    let rear = good()
        .split_once("[[camera]]")
        .unwrap()
        .1
        .replace("id = \"front\"\ntimeout-ms = 100", "id = \"rear\"");
    let text = format!(
        "{}\n[fail-safe]\ncamera-timeout-ms = 250\n\n[[camera]]{rear}",
        good()
    );
    let cfg = parse(&text).unwrap();
    let described = cfg.describe();
    let fail_safe = &described[described.find("[fail-safe]").unwrap()..];
    assert!(
        fail_safe.starts_with("[fail-safe]\ncamera-timeout-ms = 250"),
        "{described}"
    );
    let timeouts: Vec<&str> = described
        .lines()
        .filter(|l| l.starts_with("timeout-ms = "))
        .collect();
    assert_eq!(
        timeouts,
        ["timeout-ms = 100", "timeout-ms = 250"],
        "{described}"
    );
}

#[test]
fn a_camera_may_name_a_model_of_its_own() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let second = good().split_once("[[camera]]").unwrap().1.replace(
        "id = \"front\"",
        "id = \"rear\"\nmodel = \"models/default.json\"",
    );
    let text = format!("{}[[camera]]{second}", good());
    let cfg = Config::from_toml_str(&text, &fixtures.join("rig.toml")).unwrap();
    assert!(
        cfg.model_of(0).classifier.is_none(),
        "front keeps builtin:thesis"
    );
    assert!(cfg.model_of(1).classifier.is_some(), "rear runs its own");
    assert_eq!(
        *cfg.model_source_of(1),
        grassd::config::ModelSource::File(fixtures.join("models/default.json"))
    );
    let described = cfg.describe();
    let rear = &described[described.find("id = \"rear\"").unwrap()..];
    assert!(
        rear.contains("models/default.json") && rear.contains("# classifier: trees + network"),
        "{described}"
    );
    // The default averages the frame network: without AVX2 + FMA that camera is warned about.
    use grassd::vision::net_infer::Kernels;
    let why = cfg.network_cost_warning(Kernels::Plain).expect("warned");
    assert!(
        why.starts_with("camera(s) rear:") && why.contains("no AVX2") && why.contains("trees.json"),
        "{why}"
    );
    assert_eq!(cfg.network_cost_warning(Kernels::Avx2Fma), None);
    let trees = text.replace("models/default.json", "models/trees.json");
    let cfg_trees = Config::from_toml_str(&trees, &fixtures.join("rig.toml")).unwrap();
    assert_eq!(cfg_trees.network_cost_warning(Kernels::Plain), None);

    // A pose that sees no ground is the pose's error, not its model's.
    let (head, tail) = text.rsplit_once("pitch = 45.0").unwrap();
    let looks_up = format!("{head}pitch = -10.0{tail}");
    let err = Config::from_toml_str(&looks_up, &fixtures.join("rig.toml")).unwrap_err();
    assert_eq!(err.key, "camera[1].calibration.pose", "{err}");
    assert_eq!(err.line, Some(head.lines().count()), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("ground projection: no ground in view") && !msg.contains("with model"),
        "{msg}"
    );
    // A pose value past any robot's: named at its own key.
    let (head, tail) = text.rsplit_once("yaw = 0.0").unwrap();
    let spun = format!("{head}yaw = 1e20{tail}");
    let err = Config::from_toml_str(&spun, &fixtures.join("rig.toml")).unwrap_err();
    assert_eq!(err.key, "camera[1].calibration.pose.yaw", "{err}");
    assert!(err.to_string().contains("is not in -360..=360"), "{err}");

    let text = text.replace("models/default.json", "no-such-model.json");
    let err = parse(&text).unwrap_err();
    assert_names(&err, line_of(&text, "no-such-model"), "camera[1].model");
    assert!(
        err.to_string().contains("/etc/grassd/no-such-model.json"),
        "{err}"
    );
}

#[test]
fn a_toml_syntax_error_names_file_and_line() {
    let text = good().replace("bins = 720", "bins = = 720");
    let err = parse(&text).unwrap_err();
    assert_eq!(err.line, Some(line_of(&text, "bins")), "{err}");
    assert!(err.to_string().starts_with(FILE), "{err}");
}

#[test]
fn a_missing_file_is_a_read_error_naming_the_file() {
    let err = Config::load(Path::new("/nonexistent/grassd.toml")).unwrap_err();
    assert!(matches!(err.kind, ConfigErrorKind::Read(_)));
    assert!(
        err.to_string().starts_with("/nonexistent/grassd.toml: "),
        "{err}"
    );
}

#[test]
fn check_config_exits_2_on_a_bad_file_and_prints_the_location() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(
        &path,
        good().replace("workers = 2", "workers = 2\nbogus = 1"),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_grassd"))
        .arg("check-config")
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("{}:2: bogus:", path.display())),
        "{stderr}"
    );
}

#[test]
fn check_config_prints_every_shipped_config_and_warns_where_real_cameras_get_the_thesis_model() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // systemd/grassd.toml as the install steps lay it out: /etc/grassd/ with model.json.
    let etc = tempfile::tempdir().unwrap();
    std::fs::copy(
        root.join("systemd/grassd.toml"),
        etc.path().join("grassd.toml"),
    )
    .unwrap();
    std::fs::copy(
        root.join("fixtures/models/default.json"),
        etc.path().join("model.json"),
    )
    .unwrap();
    // The same with the model's threshold re-chosen by grassd calibrate (as its file says).
    let calibrated = tempfile::tempdir().unwrap();
    std::fs::copy(
        root.join("systemd/grassd.toml"),
        calibrated.path().join("grassd.toml"),
    )
    .unwrap();
    let mut model: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("fixtures/models/default.json")).unwrap(),
    )
    .unwrap();
    model["classifier"]["operating_point"]["chosen_on"] =
        "grassd calibrate on 10 frames (5000 blocks) of /var/lib/grassd/labelled".into();
    std::fs::write(
        calibrated.path().join("model.json"),
        serde_json::to_string(&model).unwrap(),
    )
    .unwrap();
    // (config, path, warned of the thesis method, warned of a training threshold)
    for (rel, path, warned, uncalibrated) in [
        (
            "systemd/grassd.toml",
            etc.path().join("grassd.toml"),
            false,
            true,
        ),
        (
            "systemd/grassd.toml, calibrated model",
            calibrated.path().join("grassd.toml"),
            false,
            false,
        ),
        // the rig file names the thesis model for `grassd freespace`: as a daemon config, it
        // is warned about
        (
            "hw/rigs/six-dfk21af04.toml",
            root.join("hw/rigs/six-dfk21af04.toml"),
            true,
            false,
        ),
        (
            "fixtures/configs/replay-two.toml",
            root.join("fixtures/configs/replay-two.toml"),
            false,
            false,
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_grassd"))
            .arg("check-config")
            .arg(&path)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        // The shipped hardware configs may name backends this build lacks: that must then be
        // the (clear) reason, nothing else.
        if out.status.code() == Some(2) && stderr.contains("is not built into this grassd") {
            continue;
        }
        assert!(out.status.success(), "{rel}: {stderr}");
        assert!(stdout.contains("[[camera]]"), "{rel}: {stdout}");
        assert_eq!(
            stdout.contains("# WARNING: camera(s) ")
                && stdout.contains("run the thesis method as written"),
            warned,
            "{rel}: {stdout}"
        );
        assert_eq!(
            stdout.contains("# WARNING: camera(s) ")
                && stdout.contains("with the threshold chosen on its training frames"),
            uncalibrated,
            "{rel}: {stdout}"
        );
    }
}

#[test]
fn a_missing_required_key_names_its_table_and_the_key() {
    let text = good().replace(
        "pose = { x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }\n",
        "",
    );
    let err = parse(&text).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "[camera.calibration]"),
        "camera[0].calibration.pose",
    );
    assert!(err.to_string().contains("missing field"), "{err}");
}

#[test]
fn a_wrong_value_inside_a_camera_source_names_its_key_and_line_not_the_section() {
    for (add, key, says) in [
        ("fps = \"ten\"", "camera[0].source.fps", "expected f64"),
        (
            "loop = \"yes\"",
            "camera[0].source.loop",
            "expected a boolean",
        ),
        (
            "faults = [ { at-frame = 1, kind = \"stall\" } ]",
            "camera[0].source.faults",
            "missing field `duration-ms`",
        ),
    ] {
        let text = good().replace("dir = \"/tmp\"", &format!("dir = \"/tmp\"\n{add}"));
        let err = parse(&text).expect_err(add);
        assert_names(&err, line_of(&text, add), key);
        assert!(err.to_string().contains(says), "{err}");
    }
}

#[test]
fn inline_intrinsics_no_lens_can_have_name_the_field_and_its_line() {
    let text = good().replace(
        "profile = \"dfk21af04\"\n",
        "",
    ) + "[camera.calibration.intrinsics]\nwidth = 640\nheight = 480\nfx = 800.0\nfy = 800.0\ncx = 10000.0\ncy = 240.0\n";
    let err = parse(&text).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "cx = 10000.0"),
        "camera[0].calibration.intrinsics.cx",
    );
    assert!(err.to_string().contains("outside the image"), "{err}");
}

#[test]
fn an_unknown_key_in_a_camera_source_names_the_source_key() {
    let text = good().replace("dir = \"/tmp\"", "dir = \"/tmp\"\nframerate = 30");
    let err = parse(&text).unwrap_err();
    assert_names(
        &err,
        line_of(&text, "framerate"),
        "camera[0].source.framerate",
    );
}

#[test]
fn names_iceoryx2_would_refuse_and_too_many_subscribers_are_refused_at_their_own_line() {
    let long = "n".repeat(300);
    let cases = [
        (
            format!("workers = 2\nnode-name = \"{long}\""),
            "node-name",
            "invalid node name",
        ),
        // iceoryx2's node limit, not its service names' 255.
        (
            format!("workers = 2\nnode-name = \"{}\"", "n".repeat(129)),
            "node-name",
            "(iceoryx2 node names are 1 to 128 bytes)",
        ),
        (
            "workers = 2\nnode-name = \"\"".to_string(),
            "node-name",
            "it is empty",
        ),
        (
            "workers = 2\nnode-name = \"a\\nb\"".to_string(),
            "node-name",
            "it must be printable ASCII",
        ),
        (
            "workers = 2\nnode-name = \"grassd\\u001b[2J\"".to_string(),
            "node-name",
            "it must be printable ASCII",
        ),
        (
            "workers = 2\n[publish]\nframes = false\nservice-prefix = \"grassd\\tmower\""
                .to_string(),
            "publish.service-prefix",
            "bytes of printable ASCII",
        ),
        (
            format!("workers = 2\n[publish]\nframes = false\nservice-prefix = \"{long}\""),
            "publish.service-prefix",
            "must be 1..=100 bytes",
        ),
        (
            "workers = 2\n[publish]\nframes = false\nservice-prefix = \"a/b\"".to_string(),
            "publish.service-prefix",
            "contain no '/'",
        ),
        (
            "workers = 2\n[publish]\nframes = false\nmax-subscribers = 100000000".to_string(),
            "publish.max-subscribers",
            "is not in 1..=64",
        ),
    ];
    for (replace, key, says) in cases {
        // The [publish] table must come before [freespace]'s, so it goes at the top.
        let text = good().replacen("workers = 2", &replace, 1);
        let text = if replace.contains("[publish]") {
            let (publish, rest) = text.split_once("\nmodel = ").unwrap();
            let (head, table) = publish.split_once("\n[publish]").unwrap();
            format!("{head}\nmodel = {rest}\n[publish]{table}\n")
        } else {
            text
        };
        let err = parse(&text).expect_err(key);
        // The error points at the key's own line, not the table's or none.
        let leaf = key.rsplit('.').next().unwrap();
        assert_names(&err, line_of(&text, &format!("{leaf} = ")), key);
        assert!(err.to_string().contains(says), "{err}");
    }
}

#[test]
fn bands_per_frame_defaults_to_one_and_out_of_range_names_the_key() {
    assert_eq!(parse(&good()).unwrap().bands_per_frame, 1);
    let text = good().replace("workers = 2", "workers = 2\nbands-per-frame = 3");
    assert_eq!(parse(&text).unwrap().bands_per_frame, 3);
    for bad in ["0", "17"] {
        let text = good().replace(
            "workers = 2",
            &format!("workers = 2\nbands-per-frame = {bad}"),
        );
        let err = parse(&text).unwrap_err();
        assert_names(&err, 2, "bands-per-frame");
        assert!(err.to_string().contains("must be 1..=16"), "{err}");
    }
}

#[test]
fn values_that_size_memory_or_time_are_bounded_and_name_their_key() {
    // (inserted after `workers = 2` or replacing a line, key, what the message says)
    let cases = [
        (
            "workers = 2",
            "workers = 100000",
            "workers",
            "more than 256",
        ),
        (
            "workers = 2",
            "workers = 2\nqueue-depth = 1000000000",
            "queue-depth",
            "more than 1024",
        ),
        (
            "workers = 2",
            "workers = 2\nbuffers-per-camera = 1000000000",
            "buffers-per-camera",
            "more than 4096",
        ),
        (
            "[freespace]",
            "[fail-safe]\nstats-interval-s = 1e20\n[freespace]",
            "fail-safe.stats-interval-s",
            "one day",
        ),
        (
            "bins = 720",
            "bins = 720\nrate-hz = 1e-300",
            "freespace.rate-hz",
            "rate-hz must be in 1..=200",
        ),
        (
            "bins = 720",
            "bins = 2",
            "freespace.bins",
            "out of range 36..=1440",
        ),
        (
            "bins = 720",
            "bins = 720\nangle-min-deg = nan",
            "freespace.angle-min-deg",
            "-360..=360",
        ),
        (
            "bins = 720",
            "bins = 720\nangle-min-deg = 1e39",
            "freespace.angle-min-deg",
            "-360..=360",
        ),
        (
            "timeout-ms = 100",
            "timeout-ms = 100\nwidth = 100000",
            "camera[0].width",
            "more than 16384",
        ),
        // A result an hour old must never count as the camera's current view.
        (
            "timeout-ms = 100",
            "timeout-ms = 3600000",
            "camera[0].timeout-ms",
            "must be in 1..=5000 (ms)",
        ),
        (
            "timeout-ms = 100",
            "timeout-ms = 0",
            "camera[0].timeout-ms",
            "must be in 1..=5000 (ms)",
        ),
        (
            "[freespace]",
            "[fail-safe]\ncamera-timeout-ms = 5001\n[freespace]",
            "fail-safe.camera-timeout-ms",
            "must be in 1..=5000 (ms)",
        ),
        // Values that used to pass check-config and fail only when the daemon started.
        (
            "[freespace]",
            "[fail-safe]\nreopen-backoff-initial-ms = 0\n[freespace]",
            "fail-safe.reopen-backoff-initial-ms",
            "must be > 0",
        ),
        (
            "workers = 2",
            "workers = 2\nlog-level = \"verbose\"",
            "log-level",
            "is not a level",
        ),
        (
            "workers = 2",
            "workers = 2\nlog-level = \"\"",
            "log-level",
            "is empty",
        ),
        // Zero would declare every camera down before it could deliver.
        (
            "[freespace]",
            "[fail-safe]\nready-timeout-ms = 0\n[freespace]",
            "fail-safe.ready-timeout-ms",
            "must be in 1..=600000",
        ),
        (
            "[freespace]",
            "[fail-safe]\nreopen-backoff-max-ms = 100000000000\n[freespace]",
            "fail-safe.reopen-backoff-max-ms",
            "must be in 1..=600000",
        ),
    ];
    for (find, replace, key, says) in cases {
        let text = good().replace(find, replace);
        let err = parse(&text).expect_err(replace);
        let needle = replace
            .lines()
            .find(|l| !l.starts_with('[') && !find.contains(*l))
            .unwrap();
        assert_names(&err, line_of(&text, needle), key);
        assert!(err.to_string().contains(says), "{err}");
    }
}

/// A filter that names only other targets keeps grassd's warnings (a bare `warn` default);
/// one with a default of its own, or a bare level, is as written.
#[test]
fn a_log_filter_that_does_not_name_grassd_still_shows_its_warnings() {
    use grassd::config::log_filter;
    assert_eq!(log_filter("iceoryx2=info"), "warn,iceoryx2=info");
    assert_eq!(
        log_filter("grassd::capture=debug"),
        "warn,grassd::capture=debug"
    );
    assert_eq!(log_filter("info,iceoryx2=debug"), "info,iceoryx2=debug");
    assert_eq!(log_filter("debug"), "grassd=debug,iceoryx2=warn");
}

/// A second camera copied from the first without editing its pose is warned about, naming
/// both; cameras at different poses are not.
#[test]
fn a_camera_copied_with_the_same_pose_is_warned_about() {
    let one = good();
    assert_eq!(parse(&one).unwrap().pose_warning(), None);
    let camera = &one[one.find("[[camera]]").unwrap()..];
    let copied = format!(
        "{one}\n{}",
        camera.replace("id = \"front\"", "id = \"rear\"")
    );
    let why = parse(&copied).unwrap().pose_warning().expect("a warning");
    assert!(why.contains("rear = front"), "{why}");
    let turned = format!(
        "{one}\n{}",
        camera
            .replace("id = \"front\"", "id = \"rear\"")
            .replace("yaw = 0.0", "yaw = 180.0")
    );
    assert_eq!(parse(&turned).unwrap().pose_warning(), None);
}

/// A camera whose timeout is not above one and a half frame periods would go stale between
/// frames on time: check-config says so, naming it; a longer timeout is quiet.
#[test]
fn a_camera_timeout_within_its_frame_period_is_warned_about() {
    let slow = good().replace("dir = \"/tmp\"", "dir = \"/tmp\"\nfps = 5");
    let why = parse(&slow).unwrap().timeout_warning().expect("a warning");
    assert!(
        why.contains("front (timeout-ms 100, a frame every 200 ms)"),
        "{why}"
    );
    let fine = slow.replace("timeout-ms = 100", "timeout-ms = 500");
    assert_eq!(parse(&fine).unwrap().timeout_warning(), None);
    // No rate given: nothing to compare with.
    assert_eq!(parse(&good()).unwrap().timeout_warning(), None);
}

#[test]
fn a_model_whose_grid_overflows_the_mask_message_names_the_camera_and_the_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("fine.json");
    let mut model = grassd::vision::Model::thesis_default();
    // 640x480 in 5-pixel blocks: 128 x 96 = 12288 cells, more than a mask holds (8192)
    model.block = 5;
    model.stride = 5;
    model.save(&model_path).unwrap();
    let text = good().replace(
        "model = \"builtin:thesis\"",
        &format!("model = {:?}", model_path.display().to_string()),
    );
    let err = parse(&text).unwrap_err();
    let msg = err.to_string();
    assert_eq!(err.line, Some(line_of(&text, "id = \"front\"")), "{msg}");
    for says in ["\"front\"", "fine.json", "12288 cells", "8192"] {
        assert!(msg.contains(says), "{says} not in: {msg}");
    }
    // Coarser blocks fit.
    model.block = 10;
    model.stride = 10;
    model.save(&model_path).unwrap();
    parse(&text).expect("64 x 48 cells fit");
}

#[test]
fn a_stride_larger_than_the_block_is_refused_by_check_config_not_at_the_first_frame() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("gappy.json");
    let mut model = grassd::vision::Model::thesis_default();
    model.stride = 40; // blocks of 31 leave unseen stripes between them
    model.save(&model_path).unwrap();
    let text = good().replace(
        "model = \"builtin:thesis\"",
        &format!("model = {:?}", model_path.display().to_string()),
    );
    let msg = parse(&text).unwrap_err().to_string();
    assert!(
        msg.contains("\"front\"") && msg.contains("ground projection"),
        "{msg}"
    );
}

#[test]
fn run_listen_and_bench_refuse_durations_and_sizes_they_cannot_hold_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.toml");
    std::fs::write(&path, good()).unwrap();
    // Never the production prefix, should a refusal regress and a daemon start.
    let config = path.display().to_string();
    let prefix = format!("gt-refuse-{}", std::process::id());
    let under_a_file = format!("{config}/pictures");
    for (mut args, flag) in [
        (
            vec!["run", "--config", &config, "--duration", "1e30"],
            "--duration",
        ),
        (
            vec!["run", "--config", &config, "--duration=-1"],
            "--duration",
        ),
        (
            vec!["run", "--config", &config, "--status-every", "inf"],
            "--status-every",
        ),
        (
            vec!["listen", "--prefix", "grassd-never", "--duration", "1e30"],
            "--duration",
        ),
        (
            vec!["listen", "--prefix", "grassd-never", "--interval", "nan"],
            "--interval",
        ),
        // Sizes that used to be allocated or turned into a Duration before being checked.
        (
            vec![
                "listen",
                "--prefix",
                "grassd-never",
                "--sectors",
                "100000000000",
            ],
            "--sectors",
        ),
        (
            vec!["bench", "pipeline", "--cameras", "1", "--seconds", "1e300"],
            "--seconds",
        ),
        (
            vec!["bench", "pipeline", "--cameras", "1", "--warmup", "1e300"],
            "--warmup",
        ),
        (
            vec!["bench", "pipeline", "--cameras", "1", "--fps", "1e-300"],
            "--fps",
        ),
        (
            vec!["bench", "vision", "--frames", "100000000000000"],
            "--frames",
        ),
        (vec!["bench", "vision", "--pace=-30"], "--pace"),
        (vec!["bench", "vision", "--pace", "NaN"], "--pace"),
        (vec!["bench", "vision", "--pace", "1e9"], "--pace"),
        (
            vec!["run", "--config", &config, "--status-every", "1e-9"],
            "--status-every",
        ),
        (
            vec!["listen", "--prefix", "grassd-never", "--cameras", "a/b,,x"],
            "--cameras",
        ),
        (vec!["listen", "--prefix", ""], "--prefix"),
        (vec!["run", "--config", &config, "--out", &config], "--out"),
        // A folder that cannot be made: refused before the run, not after it.
        (
            vec!["run", "--config", &config, "--out", &under_a_file],
            "--out",
        ),
        (vec!["bench", "pipeline", "--warmup", "nan"], "--warmup"),
        (
            vec!["listen", "--prefix", "grassd-never", "--timeout-ms", "0"],
            "--timeout-ms",
        ),
    ] {
        if args[0] == "run" {
            args.extend(["--service-prefix", &prefix]);
        }
        let out = Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args(&args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(flag), "{args:?}: {stderr}");
    }
}

#[test]
fn check_config_loads_replay_sources_and_exits_2_naming_the_camera_and_its_source_line_when_one_cannot_be(
) {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("no-images");
    std::fs::create_dir(&empty).unwrap();
    let path = dir.path().join("replay.toml");
    std::fs::write(
        &path,
        good().replace(
            "dir = \"/tmp\"",
            &format!("dir = {:?}", empty.display().to_string()),
        ),
    )
    .unwrap();
    let mut check = Command::new(env!("CARGO_BIN_EXE_grassd"));
    let stderr = refused(check.arg("check-config").arg(&path));
    // Line 10, the camera's `[camera.source]` header (its `dir` is on line 12; line 8 is the
    // camera's id).
    assert!(
        stderr.contains(&format!(
            "{}:10: camera \"front\": replay source",
            path.display()
        )),
        "{stderr}"
    );
    assert!(stderr.contains("no-images"), "{stderr}");
}

/// Runs `cmd`, which must fail as bad input (exit 2); its stderr.
fn refused(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    stderr
}

/// A replay that would hold more frames than the process can still get in memory is refused
/// when it opens, naming the camera, the file and both sizes: the allocation that fails
/// half-way would abort the process (seen: `memory allocation of 921600 bytes failed`, signal
/// 6). Shown under an address-space limit (`ulimit -v`, 2 GB) with a sparse 1.8 GB raw file
/// (whole 640x480 frames), which takes no disk and is never read.
#[test]
fn a_replay_bigger_than_the_memory_left_is_refused_naming_the_camera_not_an_abort() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("long.rgb");
    let frames: u64 = 1953;
    std::fs::File::create(&raw)
        .unwrap()
        .set_len(frames * 640 * 480 * 3)
        .unwrap();
    let path = dir.path().join("long.toml");
    std::fs::write(
        &path,
        good().replace("dir = \"/tmp\"", "raw = \"long.rgb\""),
    )
    .unwrap();
    let stderr = refused(
        Command::new("sh")
            .args(["-c", "ulimit -v 2000000 && exec \"$0\" check-config \"$1\""])
            .arg(env!("CARGO_BIN_EXE_grassd"))
            .arg(&path),
    );
    assert!(
        stderr.contains("camera \"front\"")
            && stderr.contains("long.rgb (1953 frames): 1716 MiB of frames to hold in memory")
            && stderr.contains("address-space limit"),
        "{stderr}"
    );
}

/// Every relative replay path (`path`, `dir`, `images`, `raw`) is relative to the config file's
/// folder, not the working directory (a service runs in `/`): check-config, which opens replay
/// sources, succeeds from another directory.
#[test]
fn relative_replay_paths_are_relative_to_the_config_file_whatever_the_working_directory() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("imgs")).unwrap();
    std::fs::copy(
        root.join("fixtures/replay/weed00.jpg"),
        dir.path().join("imgs/weed00.jpg"),
    )
    .unwrap();
    for source in [
        "path = \"imgs\"",
        "path = \"imgs/weed00.jpg\"",
        "dir = \"imgs\"",
        "images = [\"imgs/weed00.jpg\"]",
    ] {
        let text = format!(
            "[[camera]]\nid = \"front\"\n[camera.source]\nbackend = \"replay\"\n{source}\n\
             [camera.calibration]\nprofile = \"dfk21af04\"\n\
             pose = {{ x = 0.0, y = 0.0, z = 0.75, yaw = 0.0, pitch = 45.0, roll = 0.0 }}\n"
        );
        let cfg = dir.path().join("grassd.toml");
        std::fs::write(&cfg, text).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_grassd"))
            .arg("check-config")
            .arg(&cfg)
            .current_dir("/")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{source}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
