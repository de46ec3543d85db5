//! Splitting one frame's vision work across several cores: contiguous bands of block-grid rows.
//!
//! A 640x480 frame takes 0.2 ms (thesis method) to 0.35-0.8 ms (learned trees) or 0.65-1.3 ms
//! (the default, trees + frame network) on one core, so six cameras at 60 fps fit one core
//! and the worker pool parallelises across cameras. One
//! camera at a high rate, or a large sensor, can still want several cores on *one* frame
//! (`bands-per-frame` in the config). The split is by rows of the block grid: band `i` owns
//! cell rows [`band_range`]`(rows, bands, i)` and writes only their statistics, reading the
//! image rows those cells cover plus a two-row margin above and below (Prewitt's 3x3 window and
//! the unconnected-pixel test's 3x3 neighbourhood). Neighbouring bands therefore both compute
//! the rows they share: the margin (2 rows each side with the default stride = block; with
//! overlapping blocks, stride < block, also the `block − stride` rows their cells share), and
//! nothing else is shared. Bands therefore give results identical to one pass (tested bit for
//! bit), and nothing is merged but disjoint sums.
//!
//! [`BandPool`] keeps `bands − 1` persistent helper threads; the calling worker runs band 0
//! itself. A frame costs one mutex-protected generation bump and one condition-variable wake
//! per helper (futex based: no allocation, so the per-frame path stays allocation free). The
//! job is a borrowed `&dyn Fn(usize)`, erased to a raw pointer while helpers run it;
//! [`BandPool::run`] does not return (even when a band panics) before every helper is done
//! with it, which is what makes the erasure sound.

use std::ops::Range;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

/// The cell rows of band `index` when `rows` grid rows are cut into `bands` contiguous bands
/// as evenly as possible (the first `rows % bands` bands get one more row).
pub fn band_range(rows: usize, bands: usize, index: usize) -> Range<usize> {
    let bands = bands.clamp(1, rows.max(1));
    let (base, extra) = (rows / bands, rows % bands);
    let start = index * base + index.min(extra);
    let len = base + usize::from(index < extra);
    start.min(rows)..(start + len).min(rows)
}

/// A helper thread's band panicked; the frame's result is incomplete.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a vision band worker panicked (band {band} of {bands})")]
pub struct BandPanicked {
    pub band: usize,
    pub bands: usize,
}

/// The job while helpers run it: a lifetime-erased `&dyn Fn(usize) + Sync`.
#[derive(Clone, Copy)]
struct JobRef(*const (dyn Fn(usize) + Sync + 'static));

// SAFETY: the pointee is `Sync`, so calling it from other threads is allowed; the pointer is
// only dereferenced while `BandPool::run` keeps the borrowed closure alive (module docs).
#[allow(unsafe_code)]
unsafe impl Send for JobRef {}

struct State {
    generation: u64,
    job: Option<JobRef>,
    /// Helpers that have not finished the current generation.
    remaining: usize,
    /// First band that panicked in the current generation.
    panicked: Option<usize>,
    shutdown: bool,
}

struct Shared {
    state: Mutex<State>,
    start: Condvar,
    done: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // Nothing panics while holding the lock, so a poisoned state is still consistent.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Persistent helper threads that run the bands of one frame (see the module docs).
pub struct BandPool {
    bands: usize,
    /// Held for a whole [`BandPool::run`]: callers sharing a pool (a worker's segmenters, or
    /// clones of a `FeatureExtractor`) take turns instead of mixing generations.
    run_lock: Mutex<()>,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for BandPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BandPool")
            .field("bands", &self.bands)
            .finish_non_exhaustive()
    }
}

impl BandPool {
    /// A pool for `bands` bands (at least 1): `bands − 1` helper threads named
    /// `<name>-band<i>`.
    ///
    /// # Errors
    /// The OS error when a thread cannot be spawned.
    pub fn new(bands: usize, name: &str) -> std::io::Result<Self> {
        let bands = bands.max(1);
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                generation: 0,
                job: None,
                remaining: 0,
                panicked: None,
                shutdown: false,
            }),
            start: Condvar::new(),
            done: Condvar::new(),
        });
        let mut pool = Self {
            bands,
            run_lock: Mutex::new(()),
            shared,
            threads: Vec::with_capacity(bands - 1),
        };
        for band in 1..bands {
            let shared = Arc::clone(&pool.shared);
            let t = std::thread::Builder::new()
                .name(format!("{name}-band{band}"))
                .spawn(move || helper(&shared, band))?;
            pool.threads.push(t);
        }
        Ok(pool)
    }

    /// Number of bands (helpers + the calling thread).
    pub fn bands(&self) -> usize {
        self.bands
    }

    /// Runs `job(band)` for every band in `0..bands()`, band 0 on the calling thread, and
    /// returns when all are done.
    ///
    /// # Errors
    /// [`BandPanicked`] when a helper's band panicked (the panic is contained; the pool stays
    /// usable). A panic of band 0 propagates to the caller after the helpers are done.
    pub fn run(&self, job: &(dyn Fn(usize) + Sync)) -> Result<(), BandPanicked> {
        if self.bands == 1 {
            job(0);
            return Ok(());
        }
        let _turn = self.run_lock.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: only the lifetime is erased. `wait_all` below (also run on unwind by
        // `WaitOnDrop`) blocks until every helper has finished this generation and the job
        // is cleared, so no helper dereferences the pointer after `job`'s borrow ends.
        #[allow(unsafe_code)]
        let erased: &'static (dyn Fn(usize) + Sync + 'static) = unsafe {
            std::mem::transmute::<&(dyn Fn(usize) + Sync), &'static (dyn Fn(usize) + Sync)>(job)
        };
        {
            let mut st = self.shared.lock();
            st.generation = st.generation.wrapping_add(1);
            st.job = Some(JobRef(erased as *const _));
            st.remaining = self.bands - 1;
            st.panicked = None;
        }
        self.shared.start.notify_all();
        let guard = WaitOnDrop(&self.shared);
        job(0);
        drop(guard);
        match self.shared.lock().panicked {
            Some(band) => Err(BandPanicked {
                band,
                bands: self.bands,
            }),
            None => Ok(()),
        }
    }
}

/// Waits for the helpers of the current generation, also when band 0 unwinds.
struct WaitOnDrop<'a>(&'a Shared);

impl Drop for WaitOnDrop<'_> {
    fn drop(&mut self) {
        let mut st = self.0.lock();
        while st.remaining > 0 {
            st = self.0.done.wait(st).unwrap_or_else(|e| e.into_inner());
        }
        st.job = None;
    }
}

fn helper(shared: &Shared, band: usize) {
    let mut seen = 0u64;
    loop {
        let job = {
            let mut st = shared.lock();
            while st.generation == seen && !st.shutdown {
                st = shared.start.wait(st).unwrap_or_else(|e| e.into_inner());
            }
            if st.shutdown {
                return;
            }
            seen = st.generation;
            st.job
        };
        let ok = match job {
            // SAFETY: the job stays alive until this helper decrements `remaining` below
            // (see `BandPool::run`).
            #[allow(unsafe_code)]
            Some(JobRef(f)) => match catch_unwind(AssertUnwindSafe(|| unsafe { (*f)(band) })) {
                Ok(()) => true,
                // Not dropped here: a payload whose drop panics would end this helper, and
                // `run` would wait for it for ever.
                Err(payload) => {
                    crate::dispose_of_panic(payload);
                    false
                }
            },
            None => true,
        };
        let mut st = shared.lock();
        if !ok && st.panicked.is_none() {
            st.panicked = Some(band);
        }
        st.remaining -= 1;
        if st.remaining == 0 {
            shared.done.notify_one();
        }
    }
}

impl Drop for BandPool {
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.start.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::RgbImage;
    use crate::vision::features::{FeatureConfig, FeatureExtractor};
    use crate::vision::{Model, Segmentation, Segmenter};
    use proptest::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Noise over stripes and a colour gradient: edges, hues and grey pixels everywhere.
    fn test_image(w: usize, h: usize, seed: u64) -> RgbImage {
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let stripe = if (x / 5 + y / 7) % 3 == 0 { 70 } else { 0 };
                let r = next();
                let i = (y * w + x) * 3;
                img.data[i] = ((x * 3 + stripe) as u64 + r % 40).min(255) as u8;
                img.data[i + 1] = ((120 + stripe) as u64 + (r >> 8) % 90).min(255) as u8;
                img.data[i + 2] = ((y * 2) as u64 + (r >> 16) % 30).min(255) as u8;
                if r % 23 == 0 {
                    let v = (r >> 24) as u8;
                    img.data[i..i + 3].copy_from_slice(&[v, v, v]);
                }
            }
        }
        img
    }

    fn thesis_model(block: usize, stride: usize) -> Model {
        let mut m = Model::thesis_default();
        m.block = block;
        m.stride = stride;
        m.hue.mean = 100.0;
        m.hue.sigma = 40.0;
        let n = (block * block) as f64;
        m.texture.area_h.mean = n * 0.3;
        m.texture.area_h.sigma = n * 0.1;
        m.texture.area_v.mean = n * 0.3;
        m.texture.area_v.sigma = n * 0.1;
        m
    }

    /// Segments `img` in one pass and in `bands` bands; both must agree bit for bit, in the
    /// block sums and in the votes and decisions.
    fn assert_bands_match_one_pass(model: &Model, img: &RgbImage, bands: usize) {
        let mut one = Segmenter::new(model, img.width, img.height).unwrap();
        let mut split = Segmenter::new(model, img.width, img.height).unwrap();
        split.set_bands(Arc::new(BandPool::new(bands, "test").unwrap()));
        assert_eq!(split.band_count(), bands.min(one.grid().rows));
        let (mut a, mut b) = (Segmentation::new(one.grid()), Segmentation::new(one.grid()));
        for _ in 0..2 {
            // Twice: scratch left over from the first frame must not leak into the second.
            one.segment(img.view(), &mut a).unwrap();
            split.segment(img.view(), &mut b).unwrap();
            if model.classifier.is_none() {
                assert_eq!(one.stats(), split.stats(), "block sums, {bands} bands");
            }
            let bits = |s: &Segmentation| s.votes.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "votes, {bands} bands");
            assert_eq!(a.grass, b.grass, "decisions, {bands} bands");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn thesis_statistics_in_bands_equal_one_pass(
            block in 3usize..=20, stride_pick in 0usize..3, w in 3usize..120, h in 3usize..110,
            bands in 2usize..=5, seed in any::<u64>(),
        ) {
            let stride = match stride_pick { 0 => block, 1 => (block / 2).max(1), _ => block + 3 };
            prop_assume!(block <= w && block <= h);
            let img = test_image(w, h, seed);
            assert_bands_match_one_pass(&thesis_model(block, stride), &img, bands);
        }

        #[test]
        fn learned_features_in_bands_equal_one_pass(
            block in 4usize..=20, stride_pick in 0usize..3, w in 4usize..120, h in 4usize..110,
            subsample in 1usize..=3, bands in 2usize..=5, seed in any::<u64>(),
        ) {
            let stride = match stride_pick { 0 => block, 1 => (block / 2).max(1), _ => block + 3 };
            prop_assume!(block <= w && block <= h && subsample <= block);
            let img = test_image(w, h, seed);
            let cfg = FeatureConfig { subsample, coarse_patch: seed % 2 == 0, ..FeatureConfig::default() };
            let mut one = FeatureExtractor::new(w, h, block, stride, cfg).unwrap();
            let mut split = one.clone();
            split.set_bands(Arc::new(BandPool::new(bands, "test").unwrap()));
            let mut a = vec![0f32; one.output_len()];
            let mut b = vec![1f32; split.output_len()];
            one.extract(img.view(), &mut a).unwrap();
            split.extract(img.view(), &mut b).unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a), bits(&b));
        }
    }

    #[test]
    fn the_shipped_models_give_the_same_mask_in_bands_on_a_real_photo() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let img = crate::frame::load_rgb(&root.join("fixtures/replay/weed00.jpg")).unwrap();
        for model in [
            "default.json",
            "trees.json",
            "mower-no-row.json",
            "thesis-31x31.model.json",
        ] {
            let m = Model::load(&root.join("fixtures/models").join(model)).unwrap();
            for bands in [2, 3, 15, 40] {
                assert_bands_match_one_pass(&m, &img, bands);
            }
        }
    }

    #[test]
    fn bands_cover_every_row_once_in_order_and_differ_by_at_most_one() {
        for rows in 0..40 {
            for bands in 1..9 {
                let n = bands.clamp(1, rows.max(1));
                let ranges: Vec<_> = (0..n).map(|i| band_range(rows, bands, i)).collect();
                let mut next = 0;
                for r in &ranges {
                    assert_eq!(r.start, next, "rows {rows} bands {bands}: {ranges:?}");
                    next = r.end;
                }
                assert_eq!(next, rows);
                let lens: Vec<_> = ranges.iter().map(|r| r.len()).collect();
                let (lo, hi) = (lens.iter().min().unwrap(), lens.iter().max().unwrap());
                assert!(hi - lo <= 1, "{lens:?}");
            }
        }
        assert_eq!(band_range(15, 2, 0), 0..8);
        assert_eq!(band_range(15, 2, 1), 8..15);
    }

    #[test]
    fn every_band_runs_once_per_call_over_many_calls() {
        let pool = BandPool::new(3, "t").unwrap();
        let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..500 {
            pool.run(&|b| {
                hits[b].fetch_add(1, Ordering::SeqCst);
            })
            .unwrap();
        }
        for h in &hits {
            assert_eq!(h.load(Ordering::SeqCst), 500);
        }
    }

    /// A panic payload that panics when dropped.
    struct PanicsWhenDropped;
    impl Drop for PanicsWhenDropped {
        fn drop(&mut self) {
            panic!("a panic payload's drop panicked");
        }
    }

    #[test]
    fn a_helper_panic_is_reported_and_the_pool_keeps_working() {
        helper_panic_is_reported(|| panic!("band 1 fails on purpose"));
    }

    #[test]
    fn a_helper_panic_whose_payload_panics_when_dropped_is_reported_too() {
        // Before, the helper died dropping the payload and `run` waited for it for ever.
        helper_panic_is_reported(|| std::panic::panic_any(PanicsWhenDropped));
    }

    fn helper_panic_is_reported(fail: impl Fn() + Sync) {
        let pool = BandPool::new(2, "t").unwrap();
        let e = pool
            .run(&|b| {
                if b == 1 {
                    fail();
                }
            })
            .unwrap_err();
        assert_eq!(e, BandPanicked { band: 1, bands: 2 });
        let n = AtomicUsize::new(0);
        pool.run(&|_| {
            n.fetch_add(1, Ordering::SeqCst);
        })
        .unwrap();
        assert_eq!(n.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn one_band_runs_on_the_caller_without_threads() {
        let pool = BandPool::new(1, "t").unwrap();
        let me = std::thread::current().id();
        pool.run(&|b| {
            assert_eq!(b, 0);
            assert_eq!(std::thread::current().id(), me);
        })
        .unwrap();
    }
}
