//! `grassd freespace`: one frame per camera → grass masks → ground projection → fused polar
//! freespace → a top-down PNG (thesis Fig. 4 style), without the daemon.
//!
//! The rig comes from a grassd config (`--config`, read and checked by the same code as
//! `check-config`: each `[[camera]]`'s calibration, the `[freespace]` bins and the model; the
//! camera sources are not opened, so a config for cameras this machine does not have still
//! works) or, without one, the reference rig of
//! `hw/rigs/six-dfk21af04.toml`. Each camera's frame is, in order of preference: its
//! `--image` (given once per camera in rig order; `-` skips a camera), or a synthetic render of
//! the demo scene (`--synthetic`), else the camera counts as down (its sector UNKNOWN). A
//! `--mask` PNG per camera (training's mask format: 255 grass, 0 not grass, 128 ignore)
//! replaces the classifier for that camera; a cell is grass only when most of its pixels are
//! 255 ("ignore" is not verified grass, so it never makes a cell free). Frames go
//! through the real `vision::Segmenter` (`--model`, default the config's model, else the thesis
//! model; `--stride` to overlap blocks).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::cli::BadInput;
use crate::config::Config;
use crate::frame::{self, RgbImage};
use crate::geometry::{
    self, fuse, synth, BinSpec, CameraCalibration, ContactRow, GroundProjector, PolarScan,
    ProjectorOptions,
};
use crate::msg::bin_kind;
use crate::vision::{BlockGrid, Model, Segmentation, Segmenter};

#[derive(Debug, clap::Args)]
pub struct FreespaceArgs {
    /// grassd config whose cameras' calibrations (and `[freespace]` bins, and model unless
    /// --model) define the rig, checked as `check-config` checks it but for the camera
    /// sources, which are not opened (so any backend's rig renders); default: the reference
    /// rig of hw/rigs/six-dfk21af04.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Image for the next camera of the rig (repeat, in rig order; `-` = no frame: camera down).
    #[arg(long = "image", value_name = "PATH")]
    pub images: Vec<String>,
    /// Grass mask PNG for the next camera (repeat, rig order; `-` = use the classifier):
    /// grey pixels of 255 grass, 0 not grass, 128 ignore (counted as not grass), as `train`
    /// reads. Replaces the classifier for that camera.
    #[arg(long = "mask", value_name = "PNG")]
    pub masks: Vec<String>,
    /// Render the built-in synthetic demo scene for every camera that has no --image.
    #[arg(long)]
    pub synthetic: bool,
    /// Camera id to treat as stale/down (repeat).
    #[arg(long = "down", value_name = "ID")]
    pub down: Vec<String>,
    /// Grass model file for every camera (default: the --config's models, each camera's own
    /// or the top-level one, else the thesis model, 31x31 blocks).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Override the model's block stride (e.g. 8: overlapping 31x31 blocks every 8 px).
    #[arg(long)]
    pub stride: Option<usize>,
    /// Where inside the lowest obstacle block the obstacle stands: `bottom-edge` (the
    /// contract, conservative) or `block-centre` (unbiased on overlapping grids).
    #[arg(long, default_value = "bottom-edge", value_parser = parse_contact)]
    pub contact: ContactRow,
    /// Write each camera's frame (e.g. the synthetic renders) as PNG into this folder.
    #[arg(long, value_name = "DIR")]
    pub save_frames: Option<PathBuf>,
    /// Output PNG.
    #[arg(short, long, default_value = "freespace.png")]
    pub output: PathBuf,
}

/// The model with its block stride overridden by `--stride`, when given.
fn with_stride(mut model: Model, stride: Option<usize>) -> anyhow::Result<Model> {
    let Some(s) = stride else {
        return Ok(model);
    };
    if model.classifier.is_some() && s != model.stride {
        // Threshold, post-filter levels and neighbour spread were chosen at the model's
        // stride; at another one they are uncalibrated (the spread then mostly recounts a
        // cell's own evidence: more obstacle, never less).
        tracing::warn!(
            "--stride {s}: the model's learned classifier was calibrated at stride {}; its grass recall at stride {s} is unmeasured (re-run grassd calibrate)",
            model.stride
        );
    }
    model.stride = s;
    model
        .validate()
        .map_err(|e| BadInput(format!("--stride {s}: {e}")))?;
    Ok(model)
}

fn parse_contact(s: &str) -> Result<ContactRow, String> {
    match s {
        "bottom-edge" => Ok(ContactRow::BottomEdge),
        "block-centre" | "block-center" => Ok(ContactRow::BlockCentre),
        other => Err(format!(
            "unknown contact row {other:?} (bottom-edge or block-centre)"
        )),
    }
}

/// One camera of the rig.
struct RigCamera {
    id: String,
    calibration: CameraCalibration,
    /// The camera's own `model` in the config, if it has one.
    own_model: Option<Model>,
}

pub fn run(args: FreespaceArgs) -> anyhow::Result<()> {
    // Where the results go, before the work.
    super::check_png_output("--output", &args.output)?;
    if let Some(dir) = args
        .save_frames
        .as_ref()
        .filter(|d| d.exists() && !d.is_dir())
    {
        return Err(super::bad_input(format!(
            "--save-frames {}: is a file, not a folder",
            dir.display()
        )));
    }
    let cli_model = match &args.model {
        Some(p) => Some((p.clone(), with_stride(Model::load_named(p)?, args.stride)?)),
        None => None,
    };
    // A config is read by the same code as `check-config` and `run` (so what they refuse is
    // refused here too, naming the line and key), with its model, or --model in its place;
    // only the camera sources are not opened.
    let (rig, bins, config_model) = match &args.config {
        Some(path) => {
            let cfg = Config::load_with(
                path,
                &crate::config::LoadOptions {
                    cameras_not_opened: true,
                    model_instead: cli_model.clone(),
                    ..Default::default()
                },
            )?;
            let rig: Vec<RigCamera> = cfg
                .cameras
                .iter()
                .map(|c| RigCamera {
                    id: c.id.clone(),
                    calibration: c.resolved,
                    own_model: c.own_model.as_ref().map(|(_, m)| m.clone()),
                })
                .collect();
            (rig, cfg.freespace.bins(), Some(cfg.model))
        }
        None => (
            geometry::reference_rig()
                .into_iter()
                .map(|(id, calibration)| RigCamera {
                    id: id.to_owned(),
                    calibration,
                    own_model: None,
                })
                .collect(),
            BinSpec::default(),
            None,
        ),
    };
    if args.images.len() > rig.len() || args.masks.len() > rig.len() {
        return Err(BadInput(format!(
            "{} --image / {} --mask given for a rig of {} cameras",
            args.images.len(),
            args.masks.len(),
            rig.len()
        ))
        .into());
    }
    for id in &args.down {
        if !rig.iter().any(|c| &c.id == id) {
            return Err(BadInput(format!("--down {id:?}: no such camera in the rig")).into());
        }
    }
    let model = match (cli_model, config_model) {
        (Some((_, m)), _) => m,
        (None, Some(m)) => with_stride(m, args.stride)?,
        (None, None) => with_stride(Model::thesis_default(), args.stride)?,
    };
    if let Some(dir) = &args.save_frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let scene = synth::demo_scene();
    let options = ProjectorOptions {
        contact: args.contact,
        ..ProjectorOptions::default()
    };

    let mut projectors = Vec::with_capacity(rig.len());
    let mut scans: Vec<Option<PolarScan>> = Vec::with_capacity(rig.len());
    for (i, cam) in rig.iter().enumerate() {
        let intr = &cam.calibration.intrinsics;
        let frame: Option<RgbImage> = match args.images.get(i).map(String::as_str) {
            Some("-") => None,
            Some(path) => Some(frame::load_rgb(Path::new(path))?),
            None if args.synthetic => Some(synth::render(&cam.calibration, &scene)),
            None => None,
        };
        let mask = match args.masks.get(i).map(String::as_str) {
            None | Some("-") => None,
            Some(path) => Some(frame::load_mask(Path::new(path))?),
        };
        if let Some(f) = &frame {
            if (f.width, f.height) != (intr.width, intr.height) {
                return Err(BadInput(format!(
                    "camera {}: frame is {}x{}, its calibration is for {}x{}",
                    cam.id, f.width, f.height, intr.width, intr.height
                ))
                .into());
            }
            if let Some(dir) = &args.save_frames {
                let out = dir.join(format!("{}.png", cam.id));
                frame::save_rgb_png(&out, f)?;
                println!("frame {}: {}", cam.id, out.display());
            }
        }
        // A model that cannot be used is bad input (exit 2), as in `check-config` and `run`.
        let own = match &cam.own_model {
            Some(m) => Some(with_stride(m.clone(), args.stride)?),
            None => None,
        };
        let mut segmenter = Segmenter::new(own.as_ref().unwrap_or(&model), intr.width, intr.height)
            .and_then(|mut s| s.refuse_if_everything_is_grass().map(|()| s))
            .map_err(|e| {
                BadInput(format!(
                    "camera {}: the model: {}",
                    cam.id,
                    crate::error_with_causes(&e)
                ))
            })?;
        let grid = segmenter.grid();
        let projector = GroundProjector::with_options(&cam.calibration, grid, &bins, options)
            .with_context(|| format!("camera {}: ground projection", cam.id))?;
        let down = args.down.contains(&cam.id);
        let seg = match (&mask, &frame) {
            _ if down => None,
            (Some(m), _) => Some(segmentation_from_mask(&cam.id, grid, m)?),
            (None, Some(f)) => {
                let mut seg = Segmentation::new(grid);
                segmenter
                    .segment(f.view(), &mut seg)
                    .with_context(|| format!("camera {}: segmenting", cam.id))?;
                Some(seg)
            }
            (None, None) => None,
        };
        let scan = seg.map(|seg| {
            let mut scan = PolarScan::new(&bins);
            projector.scan(&seg, &mut scan);
            scan
        });
        match &scan {
            Some(s) => {
                let nearest = nearest_obstacle(s, &bins);
                println!(
                    "camera {}: {} bins seen, {} obstacle bins{}",
                    cam.id,
                    s.kinds.iter().filter(|&&k| k != bin_kind::UNKNOWN).count(),
                    s.kinds.iter().filter(|&&k| k == bin_kind::OBSTACLE).count(),
                    nearest
                        .map(|(r, b)| format!(", nearest obstacle {r:.3} m at {b:+.1}°"))
                        .unwrap_or_default()
                );
            }
            None => println!("camera {}: no fresh data (down)", cam.id),
        }
        projectors.push(projector);
        scans.push(scan);
    }

    let mut fused = PolarScan::new(&bins);
    let inputs: Vec<Option<&PolarScan>> = scans.iter().map(Option::as_ref).collect();
    fuse(&inputs, &mut fused);
    let count = |k: u8| fused.kinds.iter().filter(|&&x| x == k).count();
    println!(
        "fused: {} bins: {} obstacle, {} view-limit, {} unknown",
        bins.count,
        count(bin_kind::OBSTACLE),
        count(bin_kind::VIEW_LIMIT),
        count(bin_kind::UNKNOWN)
    );
    if let Some((r, b)) = nearest_obstacle(&fused, &bins) {
        println!("nearest obstacle: {r:.3} m at {b:+.1}°");
    }
    let footprints: Vec<&GroundProjector> = projectors.iter().collect();
    geometry::render_polar_png(&args.output, &bins, &fused, &footprints)?;
    println!("wrote {}", args.output.display());
    Ok(())
}

/// Nearest OBSTACLE bin: (range m, bearing of the bin centre in degrees).
fn nearest_obstacle(scan: &PolarScan, bins: &BinSpec) -> Option<(f32, f64)> {
    (0..scan.len())
        .filter(|&b| scan.kinds[b] == bin_kind::OBSTACLE)
        .min_by(|&a, &b| scan.ranges[a].total_cmp(&scan.ranges[b]))
        .map(|b| (scan.ranges[b], bins.centre(b).to_degrees()))
}

/// A cell is grass when more than half of its mask pixels are grass (255); "ignore" (128)
/// counts as not grass. Its vote is its grass share.
fn segmentation_from_mask(
    camera: &str,
    grid: BlockGrid,
    mask: &frame::GrayImage,
) -> anyhow::Result<Segmentation> {
    if (mask.width, mask.height) != (grid.width, grid.height) {
        bail!(BadInput(format!(
            "camera {camera}: mask is {}x{}, frames are {}x{}",
            mask.width, mask.height, grid.width, grid.height
        )));
    }
    let mut seg = Segmentation::new(grid);
    for i in 0..grid.len() {
        let (x0, y0) = grid.origin(i);
        let mut grass = 0usize;
        for y in y0..y0 + grid.block {
            let row = &mask.data[y * mask.width + x0..y * mask.width + x0 + grid.block];
            grass += row.iter().filter(|&&v| v == 255).count();
        }
        seg.votes[i] = (grass as f64 / grid.block_area() as f64) as f32;
        seg.grass[i] = 2 * grass > grid.block_area();
    }
    Ok(seg)
}
