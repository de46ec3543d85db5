//! The per-worker frame processor: vision's [`Segmenter`] turns a frame into a block mask,
//! geometry's [`GroundProjector`] turns the mask into that camera's polar scan.
//!
//! One [`DaemonProcessor`] per worker thread owns one segmenter per distinct frame size (all
//! scratch memory lives there, allocated at start); the projectors are read-only tables shared
//! by every worker through an `Arc`. Results go into a pooled [`FrameResult`] that the pipeline
//! recycles, so the per-frame path allocates nothing. Stage times are summed into shared atomics
//! ([`StageTimes`]) for the stats line and `grassd bench pipeline`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::capture::{FrameBuf, FrameProcessor};
use crate::frame::monotonic_ns;
use crate::geometry::{BinSpec, GroundProjector, PolarScan};
use crate::vision::classifier::LearnedStages;
use crate::vision::{Segmentation, Segmenter, VisionError};

/// What one frame becomes.
pub struct FrameResult {
    /// The block mask (vote and grass decision per cell).
    pub seg: Segmentation,
    /// This camera's polar scan.
    pub scan: PolarScan,
    /// A copy of the frame, only when `[publish] frames = true` (else empty).
    pub rgb: Vec<u8>,
    pub width: usize,
    pub height: usize,
}

/// Summed stage times over all workers (ns) and the number of frames they cover.
#[derive(Debug, Default)]
pub struct StageTimes {
    pub frames: AtomicU64,
    /// Wall time, so it includes any time a worker waited, preempted, for its core.
    pub segment_ns: AtomicU64,
    /// The same step's thread CPU time: its cost on the core (the worker's own: with bands,
    /// the helper threads' share is not in it).
    pub segment_cpu_ns: AtomicU64,
    /// The learned path's steps inside the segment step (wall time, [`LearnedStages`] order:
    /// features, classifier, networks, decisions), over the `learned_frames` frames a
    /// learned model segmented.
    pub learned_ns: [AtomicU64; 4],
    pub learned_frames: AtomicU64,
    pub project_ns: AtomicU64,
    pub copy_ns: AtomicU64,
    /// Publishing (mask + fusion + freespace) on the sink thread.
    pub publish_ns: AtomicU64,
    pub published: AtomicU64,
    /// Per camera (config order): cells segmented, and those of them the model's grass
    /// envelope made obstacles (`vision::envelope`). Per camera because the remedy,
    /// `grassd calibrate`, is per camera: one camera whose grass lies outside the model's
    /// must not hide behind five that see ycor-like grass.
    pub envelope: Vec<EnvelopeCounts>,
}

/// One camera's cells and cells outside the grass envelope (see [`StageTimes::envelope`]).
#[derive(Debug, Default)]
pub struct EnvelopeCounts {
    pub cells: AtomicU64,
    pub outside: AtomicU64,
}

impl EnvelopeCounts {
    /// (cells, outside) now.
    pub fn load(&self) -> (u64, u64) {
        (
            self.cells.load(Ordering::Relaxed),
            self.outside.load(Ordering::Relaxed),
        )
    }
}

impl StageTimes {
    /// Stage times for `cameras` cameras.
    pub fn new(cameras: usize) -> Self {
        Self {
            envelope: (0..cameras).map(|_| EnvelopeCounts::default()).collect(),
            ..Self::default()
        }
    }

    /// (cells, outside the envelope) summed over the cameras.
    pub fn envelope_totals(&self) -> (u64, u64) {
        self.envelope
            .iter()
            .map(EnvelopeCounts::load)
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
    }

    /// Mean thread CPU time of the segment step per frame, µs.
    pub fn segment_cpu_us(&self) -> f64 {
        let n = self.frames.load(Ordering::Relaxed).max(1) as f64;
        self.segment_cpu_ns.load(Ordering::Relaxed) as f64 / n / 1e3
    }

    /// Mean per frame of a learned model's steps, µs, with their names; `None` when no frame
    /// went through a learned model.
    pub fn learned_means_us(&self) -> Option<[(&'static str, f64); 4]> {
        let n = self.learned_frames.load(Ordering::Relaxed);
        if n == 0 {
            return None;
        }
        let names = LearnedStages::default().named();
        Some(std::array::from_fn(|k| {
            (
                names[k].0,
                self.learned_ns[k].load(Ordering::Relaxed) as f64 / n as f64 / 1e3,
            )
        }))
    }

    /// Mean per frame, µs: (segment, project, publish).
    pub fn means_us(&self) -> (f64, f64, f64) {
        let n = self.frames.load(Ordering::Relaxed).max(1) as f64;
        let p = self.published.load(Ordering::Relaxed).max(1) as f64;
        (
            self.segment_ns.load(Ordering::Relaxed) as f64 / n / 1e3,
            self.project_ns.load(Ordering::Relaxed) as f64 / n / 1e3,
            self.publish_ns.load(Ordering::Relaxed) as f64 / p / 1e3,
        )
    }
}

/// Per-worker processor (see the module docs).
pub struct DaemonProcessor {
    /// Distinct segmenters, one per frame size.
    segmenters: Vec<Segmenter>,
    /// Camera index → index into `segmenters`.
    seg_of_camera: Vec<usize>,
    projectors: Arc<Vec<GroundProjector>>,
    bins: BinSpec,
    copy_frames: bool,
    stages: Arc<StageTimes>,
}

impl DaemonProcessor {
    /// `segmenters[seg_of_camera[c]]` serves camera `c`.
    pub fn new(
        segmenters: Vec<Segmenter>,
        seg_of_camera: Vec<usize>,
        projectors: Arc<Vec<GroundProjector>>,
        bins: BinSpec,
        copy_frames: bool,
        stages: Arc<StageTimes>,
    ) -> Self {
        Self {
            segmenters,
            seg_of_camera,
            projectors,
            bins,
            copy_frames,
            stages,
        }
    }
}

impl FrameProcessor for DaemonProcessor {
    type Output = FrameResult;
    type Error = VisionError;

    fn new_output(&self, camera: usize) -> FrameResult {
        let s = &self.segmenters[self.seg_of_camera[camera]];
        let grid = s.grid();
        let rgb = if self.copy_frames {
            vec![0; grid.width * grid.height * 3]
        } else {
            Vec::new()
        };
        FrameResult {
            seg: Segmentation::new(grid),
            scan: PolarScan::new(&self.bins),
            rgb,
            width: grid.width,
            height: grid.height,
        }
    }

    fn process(
        &mut self,
        camera: usize,
        frame: &FrameBuf,
        out: &mut FrameResult,
    ) -> Result<(), VisionError> {
        let t0 = monotonic_ns();
        let c0 = super::thread_cpu_ns();
        let seg = &mut self.segmenters[self.seg_of_camera[camera]];
        seg.segment(frame.view(), &mut out.seg)?;
        let t1 = monotonic_ns();
        let c1 = super::thread_cpu_ns();
        debug_assert!(
            camera < self.stages.envelope.len(),
            "StageTimes::new(cameras) sizes the envelope counts"
        );
        // Only cells a grass envelope checked count: with per-camera models, a camera whose
        // model has none would dilute the share of the others.
        if let Some(lp) = seg.learned() {
            for (sum, (_, d)) in self.stages.learned_ns.iter().zip(lp.stages().named()) {
                sum.fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
            }
            self.stages.learned_frames.fetch_add(1, Ordering::Relaxed);
        }
        if let (Some(counts), Some(lp)) = (
            self.stages.envelope.get(camera),
            seg.learned().filter(|lp| lp.has_envelope()),
        ) {
            counts
                .cells
                .fetch_add(out.seg.grass.len() as u64, Ordering::Relaxed);
            counts
                .outside
                .fetch_add(lp.vetoed() as u64, Ordering::Relaxed);
        }
        self.projectors[camera].scan_mask(&out.seg.grass, &mut out.scan);
        let t2 = monotonic_ns();
        if self.copy_frames && out.rgb.len() == frame.data.len() {
            out.rgb.copy_from_slice(&frame.data);
            self.stages
                .copy_ns
                .fetch_add(monotonic_ns() - t2, Ordering::Relaxed);
        }
        self.stages.frames.fetch_add(1, Ordering::Relaxed);
        self.stages.segment_ns.fetch_add(t1 - t0, Ordering::Relaxed);
        if let (Some(c0), Some(c1)) = (c0, c1) {
            self.stages
                .segment_cpu_ns
                .fetch_add(c1.saturating_sub(c0), Ordering::Relaxed);
        }
        self.stages.project_ns.fetch_add(t2 - t1, Ordering::Relaxed);
        Ok(())
    }
}
