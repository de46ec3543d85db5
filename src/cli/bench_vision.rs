//! `grassd bench vision`: times the production vision pipeline ([`Segmenter::segment`]) on one
//! thread for 640x480 frames and prints per-stage times, ending with `ms_per_frame=<median>`.
//!
//! The frame is `--image` resized to 640x480 (or the built-in replay fixture `weed00.jpg`,
//! embedded in the binary so the command works from anywhere). Each frame is timed on its own
//! and the median reported, so a noisy neighbour on a shared machine shows up as spread, not as
//! a shifted mean. Per-stage times come from running each stage alone over the frame
//! ([`Segmenter::time_stages`]); they do not add up exactly to the fused time.
//!
//! `--model FILE` times that model's whole vision step instead (e.g. the learned default:
//! features + classifier), and for a learned model also the median of each of its steps
//! (features, classifier, networks, decisions: [`LearnedStages`], measured in the frames
//! timed, so paced with `--pace`); `--bands N` splits each frame over N threads ([`BandPool`]) and
//! then reports wall time per frame, with the per-stage table still single-threaded. `--pace FPS`
//! sleeps between frames as a worker waits for a camera: the cost of a frame that finds caches
//! and clocks gone cold, which on this VM is well above the back-to-back figure.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::cli::BadInput;
use crate::frame::{self, RgbImage};
use crate::vision::bands::BandPool;
#[cfg(doc)]
use crate::vision::classifier::LearnedStages;
use crate::vision::{kernels, reference, Model, Segmentation, Segmenter};

/// The replay fixture used when no `--image` is given.
const BUILTIN: &[u8] = include_bytes!("../../fixtures/replay/weed00.jpg");
const WIDTH: usize = 640;
const HEIGHT: usize = 480;

#[derive(Debug, clap::Args)]
pub struct BenchVisionArgs {
    /// Image to use (resized to 640x480); default: the built-in replay fixture.
    #[arg(long, value_name = "PATH")]
    pub image: Option<PathBuf>,
    /// Block side in pixels (the thesis model's statistics, this block size).
    #[arg(long, default_value_t = 31)]
    pub block: usize,
    /// Frames to time.
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Row kernels: auto (fastest this CPU runs) or one of the names listed in the output.
    #[arg(long, default_value = "auto")]
    pub kernels: String,
    /// Model file to time instead of the thesis model (its own block size; `--block` ignored).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Split each frame over this many threads (1 = one thread).
    #[arg(long, default_value_t = 1)]
    pub bands: usize,
    /// Time the frames at this rate, sleeping between them as a worker waits for a camera's
    /// next frame (0 = back to back). Paced frames find caches and clocks gone cold, as the
    /// daemon's do; back to back is the step's best case.
    #[arg(long, value_name = "FPS", default_value_t = 0.0)]
    pub pace: f64,
    /// Write the frame's thesis block sums and votes as JSON (for
    /// `benches/opencv_baseline.py --check`); with --bands from the banded segmenter.
    #[arg(long, value_name = "FILE")]
    pub dump_stats: Option<PathBuf>,
}

fn to_640x480(img: RgbImage) -> RgbImage {
    if img.width == WIDTH && img.height == HEIGHT {
        return img;
    }
    let Some(buf) = image::RgbImage::from_raw(img.width as u32, img.height as u32, img.data) else {
        return RgbImage::new(WIDTH, HEIGHT);
    };
    let r = image::imageops::resize(
        &buf,
        WIDTH as u32,
        HEIGHT as u32,
        image::imageops::FilterType::Triangle,
    );
    RgbImage {
        width: WIDTH,
        height: HEIGHT,
        data: r.into_raw(),
    }
}

fn median(v: &mut [Duration]) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Frames one run may time (each keeps its time for the percentiles).
const MAX_FRAMES: usize = 10_000_000;

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn run(args: BenchVisionArgs) -> anyhow::Result<()> {
    if !(1..=MAX_FRAMES).contains(&args.frames) {
        return Err(BadInput(format!(
            "--frames {}: must be 1..={MAX_FRAMES}",
            args.frames
        ))
        .into());
    }
    let (img, source) = match &args.image {
        Some(p) => (crate::frame::load_rgb(p)?, p.display().to_string()),
        None => (
            frame::decode_rgb(std::path::Path::new("builtin:weed00.jpg"), BUILTIN)?,
            "built-in fixtures/replay/weed00.jpg".to_owned(),
        ),
    };
    let img = to_640x480(img);
    let model = match &args.model {
        Some(p) => Model::load_named(p).map_err(|e| BadInput(format!("--model: {e}")))?,
        None => {
            let mut m = Model::thesis_default();
            m.block = args.block;
            m.stride = args.block;
            m.validate()
                .map_err(|r| BadInput(format!("--block {}: {r}", args.block)))?;
            m
        }
    };
    if args.dump_stats.is_some() && model.classifier.is_some() {
        return Err(BadInput(
            "--dump-stats writes the thesis statistics and vote: use it with a thesis model (not a learned --model)".to_owned(),
        )
        .into());
    }
    if let Some(path) = &args.dump_stats {
        // Before the benchmark, not after it.
        crate::cli::check_output_file("--dump-stats", path)?;
    }
    if args.bands == 0 || args.bands > crate::config::MAX_BANDS_PER_FRAME {
        return Err(BadInput(format!(
            "--bands {}: must be 1..={}",
            args.bands,
            crate::config::MAX_BANDS_PER_FRAME
        ))
        .into());
    }
    let pace = match args.pace {
        0.0 => None,
        f if f.is_finite() && (0.1..=10_000.0).contains(&f) => {
            Some(Duration::from_secs_f64(1.0 / f))
        }
        f => {
            return Err(BadInput(format!(
                "--pace {f}: must be 0 (back to back) or 0.1..=10000 frames per second"
            ))
            .into())
        }
    };
    let k = match args.kernels.as_str() {
        "auto" => kernels::detect(),
        name => kernels::available()
            .into_iter()
            .find(|k| k.name == name)
            .ok_or_else(|| {
                let names: Vec<&str> = kernels::available().iter().map(|k| k.name).collect();
                BadInput(format!(
                    "--kernels {name}: not available here (have: auto, {})",
                    names.join(", ")
                ))
            })?,
    };
    let mut seg =
        Segmenter::with_kernels(&model, WIDTH, HEIGHT, k).context("building the segmenter")?;
    let mut out = Segmentation::new(seg.grid());
    let g = seg.grid();
    let mut unsplit = None;
    if args.bands > 1 {
        let pool = BandPool::new(args.bands, "bench").context("starting band threads")?;
        let mut split = Segmenter::with_kernels(&model, WIDTH, HEIGHT, k)?;
        split.set_bands(std::sync::Arc::new(pool));
        unsplit = Some(std::mem::replace(&mut seg, split));
    }
    let classifier = match &model.classifier {
        Some(c) => match &c.network {
            Some(_) => format!(
                "learned {} classifier (network kernels {})",
                c.name(),
                crate::vision::net_infer::Kernels::detect().name()
            ),
            None => format!("learned {} classifier", c.name()),
        },
        None => "thesis vote".to_owned(),
    };
    let threads = match seg.band_count() {
        1 => "one thread".to_owned(),
        n => format!("{n} bands on {n} threads"),
    };
    println!(
        "vision bench: {WIDTH}x{HEIGHT} ({source}), block {b}x{b} -> {}x{} cells, {classifier}, kernels {}, {threads}, {} frames{}",
        g.cols,
        g.rows,
        k.name,
        args.frames,
        match pace {
            Some(_) => format!(" paced at {} fps", args.pace),
            None => " back to back".to_owned(),
        },
        b = g.block
    );
    for _ in 0..args.frames.min(50) {
        seg.segment(img.view(), &mut out)?;
    }
    let mut times = Vec::with_capacity(args.frames);
    // The learned path's own steps, frame by frame as timed (paced or not).
    let mut steps: [Vec<Duration>; 4] = Default::default();
    let mut next = Instant::now();
    let mut late = 0usize;
    for _ in 0..args.frames {
        if let Some(period) = pace {
            // A frame whose slot passed during the last one waits for the next slot, as a
            // camera's next frame would: late frames must not run back to back, warm.
            next += period;
            let now = Instant::now();
            if next <= now {
                late += 1;
                while next <= now {
                    next += period;
                }
            }
            std::thread::sleep(next.saturating_duration_since(now));
        }
        let t = Instant::now();
        seg.segment(img.view(), &mut out)?;
        times.push(t.elapsed());
        if let Some(lp) = seg.learned() {
            for (v, (_, d)) in steps.iter_mut().zip(lp.stages().named()) {
                v.push(d);
            }
        }
    }
    // Stages are timed on one thread, on the thesis statistics.
    let staged = unsplit.as_mut().unwrap_or(&mut seg);
    let stage_runs = args.frames.clamp(1, 300);
    let mut st: [Vec<Duration>; 4] = Default::default();
    for _ in 0..stage_runs {
        let s = staged.time_stages(img.view(), &mut out)?;
        st[0].push(s.intensity_hue);
        st[1].push(s.gradient);
        st[2].push(s.clean_and_moments);
        st[3].push(s.classify);
    }
    let labels = [
        "intensity + hue table (R+G+B, hue bit)",
        "prewitt + threshold + bit packing",
        "unconnected removal + popcount moments",
        "statistics + decisions + vote",
    ];
    if let Some(lp) = seg.learned() {
        println!(
            "per step of the learned path (median over the {} frames timed{}):",
            args.frames,
            if pace.is_some() { ", paced" } else { "" }
        );
        for ((name, _), v) in lp.stages().named().iter().zip(steps.iter_mut()) {
            println!("  {:<42} {:>8.4} ms", name, ms(median(v)));
        }
        println!("per stage of the thesis statistics (what the thesis method's step costs; the learned path's features are one fused pass, timed above):");
    } else {
        println!("per stage (each run alone over the frame, median of {stage_runs}):");
    }
    for (l, v) in labels.iter().zip(st.iter_mut()) {
        println!("  {:<42} {:>8.4} ms", l, ms(median(v)));
    }
    let t = Instant::now();
    let _ = reference::segment(&model, img.view())?;
    println!(
        "  {:<42} {:>8.4} ms (one frame, for scale)",
        "scalar reference (whole method)",
        ms(t.elapsed())
    );
    let med = median(&mut times);
    let p10 = times[times.len() / 10];
    let p90 = times[times.len() * 9 / 10];
    println!(
        "fused segment: median {:.4} ms, p10 {:.4} ms, p90 {:.4} ms, min {:.4} ms, {:.1} Mpixel/s, {:.0} frames/s",
        ms(med),
        ms(p10),
        ms(p90),
        ms(times[0]),
        (WIDTH * HEIGHT) as f64 / med.as_secs_f64() / 1e6,
        1.0 / med.as_secs_f64()
    );
    if late > 0 {
        println!(
            "{late} of {} frames missed their slot (the step or the host was slower than --pace {}) and waited for the next",
            args.frames, args.pace
        );
    }
    if let Some(path) = &args.dump_stats {
        // From the segmenter that was timed (banded with --bands).
        seg.segment(img.view(), &mut out)?;
        let cells: Vec<serde_json::Value> = seg
            .stats()
            .iter()
            .zip(&out.votes)
            .map(|(s, v)| {
                serde_json::json!({
                    "hue_grass": s.hue_grass, "area_h": s.area_h, "area_v": s.area_v,
                    "sum_gx": s.sum_gx, "sum_gy": s.sum_gy, "m00": s.m00, "m10": s.m10,
                    "m01": s.m01, "vote": v,
                })
            })
            .collect();
        let doc =
            serde_json::json!({"cols": g.cols, "rows": g.rows, "block": g.block, "cells": cells});
        crate::frame::write_atomically(path, &serde_json::to_vec_pretty(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("block sums and votes written to {}", path.display());
    }
    println!("ms_per_frame={:.4}", ms(med));
    Ok(())
}
