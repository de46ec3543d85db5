//! The network's inference pass as the pipeline runs it (issue 7): batch norm folded into the
//! weights, every buffer allocated once, and AVX2 + FMA kernels when the CPU has them.
//!
//! [`Net::forward`](super::net::Net::forward) is the reference: plain layers, batch norm
//! applied as its own step, a fresh map per layer. This runs the same network with each
//! layer a convolution, a bias and a ReLU, in buffers kept between frames, so a frame costs
//! no allocation. Three builds of the layers: plain loops with the channel counts as
//! constants (the scalar path, and what a CPU without AVX2 runs); explicit AVX2 + FMA kernels
//! that keep each output pixel's accumulators in registers across all taps, for 4 (stem) or
//! 2 (pointwise) neighbouring pixels at once so that they share each weight load (the shape
//! measured by `examples/net_cost.rs`); and the same in AVX-512F (16 channels a register,
//! 8 and 8 pixels at once), which computes every lane by the same operations in the same
//! order, so it gives the AVX2 kernels' bits. AVX-512 took the default's whole vision step
//! from a median of 0.88-0.97 ms to 0.68-0.73 ms (`grassd bench vision --model
//! fixtures/models/default.json`, four interleaved pairs, 2026-12-25, AMD Zen 5; with the
//! coarse image's faster sums, README: Measured numbers). There the pointwise step's 8 pixels
//! also run their depthwise taps together, so that the multiply-add chains of 8 pixels
//! overlap (the same in the AVX2 kernels measured no faster).
//!
//! The pipeline's pass ([`NetRunner::cell_logits`], [`NetRunner::forward_tiles`]) never
//! builds the 7-plane input: its planes are affine in the frame's 4x4 tile means, so each
//! frame's moments are folded into the stem's weights
//! ([`FrameStem`]) and the stem reads the 3 means (3 of the 7 planes' multiply-adds, and no
//! 538 KB input map at 640x480); training scores frames through the same pass, so the
//! threshold is chosen on the pipeline's numbers to the bit. Folding and FMA change rounding,
//! so the fast passes agree with the reference to a relative 1e-4, not bit for bit (proptests
//! below, every kernel set).

use super::net::{self, Folded, Map, NetworkTerm, TileMeans, INPUT_PLANES, STAGES, STEM, WIDTH};

/// Which build of the layers runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernels {
    Plain,
    /// AVX2 + FMA (x86-64, detected at runtime).
    Avx2Fma,
    /// AVX-512F for the stages and the stem on the tile means, AVX2 + FMA for the 7-plane
    /// stem (x86-64 with all three, detected at runtime). The same bits as `Avx2Fma`.
    Avx512,
}

impl Kernels {
    /// The fastest set this CPU runs.
    pub fn detect() -> Kernels {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            if std::is_x86_feature_detected!("avx512f") {
                return Kernels::Avx512;
            }
            return Kernels::Avx2Fma;
        }
        Kernels::Plain
    }

    /// The set's name in benchmarks' output.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Plain => "plain",
            Kernels::Avx2Fma => "avx2+fma",
            Kernels::Avx512 => "avx-512",
        }
    }

    /// Whether this CPU runs this set.
    pub fn runs_here(self) -> bool {
        match (self, Kernels::detect()) {
            (Kernels::Plain, _) | (_, Kernels::Avx512) => true,
            (Kernels::Avx2Fma, best) => best == Kernels::Avx2Fma,
            (Kernels::Avx512, _) => false,
        }
    }

    /// Every set this CPU runs (for the tests and `examples/net_cost.rs`).
    pub fn available() -> Vec<Kernels> {
        [Kernels::Plain, Kernels::Avx2Fma, Kernels::Avx512]
            .into_iter()
            .filter(|k| k.runs_here())
            .collect()
    }
}

/// A network term ready to score frames: each network's folded weights and the per-frame
/// buffers. With several networks, each runs in the same buffers from the same tile means and
/// their logit maps are averaged.
#[derive(Clone, Debug)]
pub struct NetRunner {
    members: Vec<Folded>,
    kernels: Kernels,
    tiles: TileMeans,
    frame_stem: FrameStem,
    stem: Map,
    a: Map,
    b: Map,
    logit: Map,
    /// The mean of the members' logit maps (unused with one member).
    mean: Map,
}

/// The stem with one frame's input folded in. The input's planes are affine in the tile
/// means v: normalised colour (v - mean) * inv, raw colour v / 255, and the row. So the
/// stem's 7-plane tap is, on the 3 means, `w` (`[tap][3][STEM]`: the colour weights times
/// inv plus the raw weights / 255) plus a tap constant: `offset` (`[tap][STEM]`: -mean * inv
/// through the colour weights) plus the row weight times the tap's row. 3 planes where the
/// input had 7, and no input map to build: the means are the whole input.
#[derive(Clone, Debug, Default)]
struct FrameStem {
    w: Vec<f32>,
    offset: Vec<f32>,
    /// `[tap][STEM]`: the row plane's weights.
    row_w: Vec<f32>,
}

const TAPS: usize = 9;
/// The planes of [`TileMeans`].
const MEANS: usize = 3;

impl FrameStem {
    /// Folds the moments of `tiles` into `stem_w` (`[tap][INPUT_PLANES][STEM]`), reusing the
    /// buffers; in f64, rounded once.
    fn fold(&mut self, stem_w: &[f32], tiles: &TileMeans) {
        self.w.resize(TAPS * MEANS * STEM, 0.0);
        self.offset.resize(TAPS * STEM, 0.0);
        self.row_w.resize(TAPS * STEM, 0.0);
        for t in 0..TAPS {
            let at = |plane: usize, o: usize| stem_w[(t * INPUT_PLANES + plane) * STEM + o] as f64;
            for o in 0..STEM {
                let mut offset = 0.0;
                for c in 0..MEANS {
                    self.w[(t * MEANS + c) * STEM + o] =
                        (at(c, o) * tiles.inv[c] + at(3 + c, o) / 255.0) as f32;
                    offset -= at(c, o) * tiles.inv[c] * tiles.mean[c];
                }
                self.offset[t * STEM + o] = offset as f32;
                self.row_w[t * STEM + o] = at(6, o) as f32;
            }
        }
    }

    /// What each tap adds whatever the means, for stem output row `oy` of a `h4`-row input
    /// (`[tap][STEM]`, 0 for a tap in the padding rows), and their sum over the 9 taps plus
    /// `bias`: the start of an output all of whose taps are inside.
    fn row_constants(
        &self,
        oy: usize,
        h4: usize,
        bias: &[f32],
        consts: &mut [f32; TAPS * STEM],
        all: &mut [f32; STEM],
    ) {
        all.copy_from_slice(&bias[..STEM]);
        for t in 0..TAPS {
            let iy = (2 * oy + t / 3).checked_sub(1).filter(|&iy| iy < h4);
            let c = &mut consts[t * STEM..][..STEM];
            match iy {
                Some(iy) => {
                    let row = net::row_plane(iy, h4);
                    for o in 0..STEM {
                        c[o] = self.offset[t * STEM + o] + self.row_w[t * STEM + o] * row;
                        all[o] += c[o];
                    }
                }
                None => c.fill(0.0),
            }
        }
    }
}

/// Output side of a 3x3 convolution with padding = dilation (as the reference).
fn out_len(n: usize, stride: usize) -> usize {
    n.div_ceil(stride)
}

fn reshape(m: &mut Map, h: usize, w: usize, c: usize) {
    (m.h, m.w, m.c) = (h, w, c);
    m.data.resize(h * w * c, 0.0);
}

impl NetRunner {
    /// A runner with `kernels`, or with the fastest set this CPU runs ([`Kernels::detect`])
    /// when it does not run `kernels`: vector kernels are only ever run where detection
    /// found their instructions.
    pub fn new(term: &NetworkTerm, kernels: Kernels) -> NetRunner {
        debug_assert!(!term.nets.is_empty(), "a network term has a network");
        let kernels = if kernels.runs_here() {
            kernels
        } else {
            Kernels::detect()
        };
        NetRunner {
            members: term.nets.iter().map(net::Net::folded).collect(),
            kernels,
            tiles: TileMeans::default(),
            frame_stem: FrameStem::default(),
            stem: Map::default(),
            a: Map::default(),
            b: Map::default(),
            logit: Map::default(),
            mean: Map::default(),
        }
    }

    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// Scores one RGB frame: the network's logit at the centre of every cell of the
    /// `cols` x `rows` grid of `block`-pixel cells `stride` apart, into `out`. False when the
    /// frame is smaller than one input tile or `rgb` is short (then `out` is untouched).
    pub fn cell_logits(
        &mut self,
        rgb: &[u8],
        (width, height): (usize, usize),
        grid: (usize, usize),
        cells: (usize, usize),
        out: &mut [f32],
    ) -> bool {
        let mut tiles = std::mem::take(&mut self.tiles);
        let ok = tiles.compute(rgb, width, height);
        if ok {
            let logit = self.forward_tiles(&tiles);
            // The means' map has the input's size, all `cell_logits` reads of it.
            net::cell_logits(logit, &tiles.map, grid, cells, out);
        }
        self.tiles = tiles;
        ok
    }

    /// The logit map of a frame from its tile means (the pipeline's pass, and how training
    /// scores a frame, so both give the same bits): the input folded into the stem
    /// ([`FrameStem`]); agrees with [`NetRunner::forward`] of the frame's [`net::net_input`]
    /// to a relative 1e-4.
    pub fn forward_tiles(&mut self, tiles: &TileMeans) -> &Map {
        assert_eq!(tiles.map.c, MEANS, "tile means planes");
        self.shape(tiles.map.w, tiles.map.h);
        for m in 0..self.members.len() {
            let mut fs = std::mem::take(&mut self.frame_stem);
            let w = &self.members[m];
            fs.fold(&w.stem_w, tiles);
            match self.kernels {
                Kernels::Plain => stem_folded_plain(&tiles.map, &fs, &w.stem_b, &mut self.stem),
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `NetRunner::new` keeps `Avx2Fma` only where `Kernels::detect` checked that
                // this CPU has AVX2 and FMA, the kernel's one requirement.
                #[allow(unsafe_code)]
                Kernels::Avx2Fma => unsafe {
                    avx2::stem_folded(&tiles.map, &fs, &w.stem_b, &mut self.stem)
                },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `NetRunner::new` keeps `Avx512` only where `Kernels::detect` found
                // AVX-512F (with AVX2 and FMA), the kernel's one requirement.
                #[allow(unsafe_code)]
                Kernels::Avx512 => unsafe {
                    avx512::stem_folded(&tiles.map, &fs, &w.stem_b, &mut self.stem)
                },
                #[cfg(not(target_arch = "x86_64"))]
                Kernels::Avx2Fma | Kernels::Avx512 => {
                    unreachable!("vector kernels are only detected on x86-64")
                }
            }
            self.frame_stem = fs;
            self.stages(m);
        }
        self.mean_logit()
    }

    /// Adds member `m`'s logit map into the mean (after the last member, scales it).
    fn accumulate(&mut self, m: usize) {
        let n = self.members.len();
        if n == 1 {
            return;
        }
        if m == 0 {
            reshape(&mut self.mean, self.logit.h, self.logit.w, 1);
            self.mean.data.copy_from_slice(&self.logit.data);
        } else {
            for (s, v) in self.mean.data.iter_mut().zip(&self.logit.data) {
                *s += v;
            }
        }
        if m + 1 == n {
            let inv = 1.0 / n as f32;
            self.mean.data.iter_mut().for_each(|s| *s *= inv);
        }
    }

    /// The term's logit map after every member ran: the one member's, or their mean.
    fn mean_logit(&self) -> &Map {
        if self.members.len() == 1 {
            &self.logit
        } else {
            &self.mean
        }
    }

    /// Sizes every layer's map for an input of `w4` x `h4` tiles.
    fn shape(&mut self, w4: usize, h4: usize) {
        let (h8, w8) = (out_len(h4, 2), out_len(w4, 2));
        reshape(&mut self.stem, h8, w8, STEM);
        let (h16, w16) = (out_len(h8, 2), out_len(w8, 2));
        reshape(&mut self.a, h16, w16, WIDTH);
        reshape(&mut self.b, h16, w16, WIDTH);
        reshape(&mut self.logit, h16, w16, 1);
    }

    /// The logit map of one input (from [`net::net_input`]): what
    /// [`Net::forward`](super::net::Net::forward) computes, in this runner's buffers.
    pub fn forward(&mut self, input: &Map) -> &Map {
        assert_eq!(input.c, INPUT_PLANES, "network input planes");
        self.shape(input.w, input.h);
        for m in 0..self.members.len() {
            let w = &self.members[m];
            match self.kernels {
                Kernels::Plain => stem_plain(input, &w.stem_w, &w.stem_b, &mut self.stem),
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as in `forward_tiles`; `Avx512` is kept only where AVX2 and FMA were
                // detected too. The 7-plane stem (not the pipeline's pass) has no AVX-512 build.
                #[allow(unsafe_code)]
                Kernels::Avx2Fma | Kernels::Avx512 => unsafe {
                    avx2::stem(input, &w.stem_w, &w.stem_b, &mut self.stem)
                },
                #[cfg(not(target_arch = "x86_64"))]
                Kernels::Avx2Fma | Kernels::Avx512 => {
                    unreachable!("vector kernels are only detected on x86-64")
                }
            }
            self.stages(m);
        }
        self.mean_logit()
    }

    /// Member `m`'s stages and head, from the stem's map to the logit map, then into the mean.
    fn stages(&mut self, m: usize) {
        let w = &self.members[m];
        match self.kernels {
            Kernels::Plain => {
                separable_plain::<STEM>(&self.stem, STAGES[0], &w.stages[0], &mut self.a);
                for (i, &step) in STAGES.iter().enumerate().skip(1) {
                    separable_plain::<WIDTH>(&self.a, step, &w.stages[i], &mut self.b);
                    std::mem::swap(&mut self.a, &mut self.b);
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2Fma => {
                // SAFETY: `NetRunner::new` keeps `Avx2Fma` only where `Kernels::detect` checked that
                // this CPU has AVX2 and FMA, the kernels' one requirement.
                #[allow(unsafe_code)]
                unsafe {
                    avx2::separable::<2>(&self.stem, STAGES[0], &w.stages[0], &mut self.a);
                    for (i, &step) in STAGES.iter().enumerate().skip(1) {
                        avx2::separable::<4>(&self.a, step, &w.stages[i], &mut self.b);
                        std::mem::swap(&mut self.a, &mut self.b);
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512 => {
                // SAFETY: `NetRunner::new` keeps `Avx512` only where `Kernels::detect` found
                // AVX-512F, the kernels' one requirement.
                #[allow(unsafe_code)]
                unsafe {
                    avx512::separable::<1>(&self.stem, STAGES[0], &w.stages[0], &mut self.a);
                    for (i, &step) in STAGES.iter().enumerate().skip(1) {
                        avx512::separable::<2>(&self.a, step, &w.stages[i], &mut self.b);
                        std::mem::swap(&mut self.a, &mut self.b);
                    }
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernels::Avx2Fma | Kernels::Avx512 => {
                unreachable!("vector kernels are only detected on x86-64")
            }
        }
        head(&self.a, &w.head, &mut self.logit);
        self.accumulate(m);
    }
}

/// The input pixel index read by tap `t` of output `(ox, oy)` at this stride and dilation
/// (padding = dilation), or `None` in the padding.
#[inline(always)]
fn tap(ox: usize, oy: usize, t: usize, (stride, d): (usize, usize), x: &Map) -> Option<usize> {
    let ix = (stride * ox + d * (t % 3)).checked_sub(d)?;
    let iy = (stride * oy + d * (t / 3)).checked_sub(d)?;
    (ix < x.w && iy < x.h).then_some(iy * x.w + ix)
}

/// The input pixel of tap 0 of output `(ox, oy)` when all 9 taps of the `P` outputs from
/// `ox` on are inside `x` (and those outputs inside the row of `width`): then tap `t` of
/// output `ox + p` is that pixel + `p * stride + d * (t % 3) + d * (t / 3) * x.w`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn interior<const P: usize>(
    ox: usize,
    oy: usize,
    (stride, d): (usize, usize),
    x: &Map,
    width: usize,
) -> Option<usize> {
    let last = ox + P - 1;
    let ix = (stride * ox).checked_sub(d)?;
    let iy = (stride * oy).checked_sub(d)?;
    (last < width && stride * last + d < x.w && stride * oy + d < x.h).then_some(iy * x.w + ix)
}

/// The bounds the vector `separable` kernels' loads and stores rely on, for `c` input
/// channels (panics otherwise).
#[cfg(target_arch = "x86_64")]
fn check_separable(x: &Map, st: &net::FoldedStage, out: &Map, c: usize) {
    assert!(c <= WIDTH && x.c == c && x.data.len() >= x.w * x.h * c);
    assert!(st.dw.len() >= 9 * c && st.pw.len() >= c * WIDTH && st.bias.len() >= WIDTH);
    assert!(out.c == WIDTH && out.data.len() >= out.w * out.h * WIDTH);
}

/// The bounds the vector `stem_folded` kernels' loads and stores rely on (panics otherwise).
#[cfg(target_arch = "x86_64")]
fn check_stem_folded(m: &Map, fs: &FrameStem, bias: &[f32], out: &Map) {
    assert!(m.c == MEANS && m.data.len() >= m.w * m.h * MEANS);
    assert!(fs.w.len() >= TAPS * MEANS * STEM && bias.len() >= STEM);
    assert!(out.c == STEM && out.data.len() >= out.w * out.h * STEM);
}

/// `o += x · w`, `w` laid out `[CIN][COUT]`.
#[inline(always)]
fn mat_vec<const CIN: usize, const COUT: usize>(o: &mut [f32; COUT], x: &[f32], w: &[f32]) {
    for ci in 0..CIN {
        let row = &w[ci * COUT..][..COUT];
        for co in 0..COUT {
            o[co] += x[ci] * row[co];
        }
    }
}

#[inline(always)]
fn store_relu<const N: usize>(out: &mut [f32], p: usize, o: &[f32; N]) {
    for (d, v) in out[p * N..][..N].iter_mut().zip(o) {
        *d = v.max(0.0);
    }
}

/// Dense 3x3, stride 2, padding 1, 7 planes -> STEM, bias, ReLU.
fn stem_plain(x: &Map, k: &[f32], bias: &[f32], out: &mut Map) {
    let bias: [f32; STEM] = bias.try_into().expect("STEM biases");
    for oy in 0..out.h {
        for ox in 0..out.w {
            let mut o = bias;
            for t in 0..9 {
                if let Some(i) = tap(ox, oy, t, (2, 1), x) {
                    let px = &x.data[i * INPUT_PLANES..][..INPUT_PLANES];
                    let kt = &k[t * INPUT_PLANES * STEM..][..INPUT_PLANES * STEM];
                    mat_vec::<INPUT_PLANES, STEM>(&mut o, px, kt);
                }
            }
            store_relu(&mut out.data, oy * out.w + ox, &o);
        }
    }
}

/// The stem on the tile means (3 planes) with the frame folded in ([`FrameStem`]): 3x3,
/// stride 2, padding 1 -> STEM, bias, ReLU.
fn stem_folded_plain(m: &Map, fs: &FrameStem, bias: &[f32], out: &mut Map) {
    let mut consts = [0f32; TAPS * STEM];
    let mut all = [0f32; STEM];
    for oy in 0..out.h {
        fs.row_constants(oy, m.h, bias, &mut consts, &mut all);
        for ox in 0..out.w {
            let mut o: [f32; STEM] = bias[..STEM].try_into().expect("STEM biases");
            for t in 0..TAPS {
                if let Some(i) = tap(ox, oy, t, (2, 1), m) {
                    for (a, c) in o.iter_mut().zip(&consts[t * STEM..][..STEM]) {
                        *a += c;
                    }
                    let px = &m.data[i * MEANS..][..MEANS];
                    mat_vec::<MEANS, STEM>(&mut o, px, &fs.w[t * MEANS * STEM..][..MEANS * STEM]);
                }
            }
            store_relu(&mut out.data, oy * out.w + ox, &o);
        }
    }
}

/// Depthwise 3x3 on `C` channels (stride, dilation; padding = dilation), then pointwise to
/// WIDTH, bias, ReLU.
fn separable_plain<const C: usize>(
    x: &Map,
    step: (usize, usize),
    st: &net::FoldedStage,
    out: &mut Map,
) {
    let bias: [f32; WIDTH] = st.bias.as_slice().try_into().expect("WIDTH biases");
    for oy in 0..out.h {
        for ox in 0..out.w {
            let mut m = [0f32; C];
            for t in 0..9 {
                if let Some(i) = tap(ox, oy, t, step, x) {
                    let px = &x.data[i * C..][..C];
                    for ((acc, v), k) in m.iter_mut().zip(px).zip(&st.dw[t * C..][..C]) {
                        *acc += v * k;
                    }
                }
            }
            let mut o = bias;
            mat_vec::<C, WIDTH>(&mut o, &m, &st.pw);
            store_relu(&mut out.data, oy * out.w + ox, &o);
        }
    }
}

/// 1x1 to one logit plus bias.
fn head(x: &Map, w: &[f32], out: &mut Map) {
    for (px, o) in x.data.chunks_exact(WIDTH).zip(out.data.iter_mut()) {
        *o = w[WIDTH] + px.iter().zip(w).map(|(a, b)| a * b).sum::<f32>();
    }
}

/// The same layers with explicit AVX2 + FMA kernels: per output pixel every accumulator
/// stays in a register (8 channels each) across all taps.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{interior, tap, FrameStem, Map, INPUT_PLANES, MEANS, STEM, TAPS, WIDTH};
    use crate::vision::net::FoldedStage;

    // The kernels hold the stem's 16 and a stage's 32 channels in 2 and 4 registers.
    const _: () = assert!(STEM == 16 && WIDTH == 32);

    /// Dense 3x3, stride 2, padding 1, 7 planes -> STEM (16), bias, ReLU.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn stem(x: &Map, k: &[f32], bias: &[f32], out: &mut Map) {
        const V: usize = STEM / 8;
        let cin = INPUT_PLANES;
        assert!(x.c == cin && x.data.len() >= x.w * x.h * cin);
        assert!(k.len() >= 9 * cin * STEM && bias.len() >= STEM);
        assert!(out.c == STEM && out.data.len() >= out.w * out.h * STEM);
        for oy in 0..out.h {
            let mut ox = 0;
            while ox < out.w {
                if let Some(first) = interior::<STEM_PIXELS>(ox, oy, (2, 1), x, out.w) {
                    stem_interior(x, k, bias, out, first, oy * out.w + ox);
                    ox += STEM_PIXELS;
                    continue;
                }
                // SAFETY (every load and store below): the asserts above bound each offset:
                // bias < STEM; tap pixel i < x.w * x.h so i * cin + ci < x.data.len();
                // kernel (t * cin + ci) * STEM + 8 * v + 8 <= 9 * cin * STEM; output pixel
                // (oy * out.w + ox) * STEM + STEM <= out.data.len().
                let mut acc = [_mm256_setzero_ps(); V];
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_loadu_ps(bias.as_ptr().add(8 * v));
                }
                for t in 0..9 {
                    let Some(i) = tap(ox, oy, t, (2, 1), x) else {
                        continue;
                    };
                    let px = x.data.as_ptr().add(i * cin);
                    let kt = k.as_ptr().add(t * cin * STEM);
                    for ci in 0..cin {
                        let b = _mm256_set1_ps(*px.add(ci));
                        for (v, a) in acc.iter_mut().enumerate() {
                            let kv = _mm256_loadu_ps(kt.add(ci * STEM + 8 * v));
                            *a = _mm256_fmadd_ps(b, kv, *a);
                        }
                    }
                }
                let o = out.data.as_mut_ptr().add((oy * out.w + ox) * STEM);
                for (v, a) in acc.iter().enumerate() {
                    _mm256_storeu_ps(o.add(8 * v), _mm256_max_ps(*a, _mm256_setzero_ps()));
                }
                ox += 1;
            }
        }
    }

    /// Stem outputs computed together where every tap is inside the input: each weight
    /// vector loaded once serves them all, which halves the loads that bound the per-pixel
    /// kernel (4 x 2 accumulators, within the 16 ymm registers with the weights and a
    /// broadcast; 6 measured no faster). In `stem` each pixel's sum keeps the per-pixel
    /// kernel's order (taps, then planes), so both give the same bits; in `stem_folded` the
    /// interior starts from the row's summed tap constants where an edge pixel adds its own,
    /// so the two differ by rounding only (training and the pipeline run the same kernel).
    pub(super) const STEM_PIXELS: usize = 4;
    /// Pixels whose pointwise step shares each weight load the same way (2 x 4 accumulators).
    const POINTWISE_PIXELS: usize = 2;

    /// `STEM_PIXELS` outputs of a stem from output pixel `o0` on, all taps inside (from
    /// [`interior`], whose pixel `first` is tap 0 of the first output), on `x`'s `x.c` planes
    /// with weights `k` (`[tap][x.c][STEM]`), each output starting from `start`: the bias
    /// (`stem`), or the bias and the row's tap constants (`stem_folded`).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn stem_interior(
        x: &Map,
        k: &[f32],
        start: &[f32],
        out: &mut Map,
        first: usize,
        o0: usize,
    ) {
        const V: usize = STEM / 8;
        const P: usize = STEM_PIXELS;
        let cin = x.c;
        // SAFETY: as in the caller, whose asserts hold here (k holds 9 * cin * STEM weights,
        // start STEM values); `interior` checked that every tap pixel first + 2p + tx +
        // ty * x.w is inside x, and that o0 + P - 1 is an output.
        let mut acc = [[_mm256_setzero_ps(); V]; P];
        for a in acc.iter_mut() {
            for (v, a) in a.iter_mut().enumerate() {
                *a = _mm256_loadu_ps(start.as_ptr().add(8 * v));
            }
        }
        for t in 0..9 {
            let px = x.data.as_ptr().add((first + t % 3 + (t / 3) * x.w) * cin);
            let kt = k.as_ptr().add(t * cin * STEM);
            for ci in 0..cin {
                let k0 = _mm256_loadu_ps(kt.add(ci * STEM));
                let k1 = _mm256_loadu_ps(kt.add(ci * STEM + 8));
                for (p, a) in acc.iter_mut().enumerate() {
                    let b = _mm256_set1_ps(*px.add(2 * p * cin + ci));
                    a[0] = _mm256_fmadd_ps(b, k0, a[0]);
                    a[1] = _mm256_fmadd_ps(b, k1, a[1]);
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            let o = out.data.as_mut_ptr().add((o0 + p) * STEM);
            for (v, a) in a.iter().enumerate() {
                _mm256_storeu_ps(o.add(8 * v), _mm256_max_ps(*a, _mm256_setzero_ps()));
            }
        }
    }

    /// The stem on the tile means with the frame folded in (`FrameStem`), as
    /// `stem_folded_plain`: where all 9 taps are inside, `STEM_PIXELS` outputs at once from
    /// the row's summed tap constants; elsewhere one output from its own taps' constants.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn stem_folded(m: &Map, fs: &FrameStem, bias: &[f32], out: &mut Map) {
        const P: usize = STEM_PIXELS;
        super::check_stem_folded(m, fs, bias, out);
        let mut consts = [0f32; TAPS * STEM];
        let mut all = [0f32; STEM];
        for oy in 0..out.h {
            fs.row_constants(oy, m.h, bias, &mut consts, &mut all);
            let mut ox = 0;
            while ox < out.w {
                // SAFETY (every load and store below): the asserts above bound each offset:
                // `consts` and `all` hold TAPS * STEM and STEM values; a tap's pixel
                // i < m.w * m.h (from `tap`, or from `interior`, which checked all 9 taps of
                // the P outputs), so i * MEANS + ci < m.data.len(); weights
                // (t * MEANS + ci) * STEM + 8 + 8 <= TAPS * MEANS * STEM; output pixel
                // (oy * out.w + ox + p) * STEM + STEM <= out.data.len() for ox + p < out.w.
                if let Some(first) = interior::<P>(ox, oy, (2, 1), m, out.w) {
                    stem_interior(m, &fs.w, &all, out, first, oy * out.w + ox);
                    ox += P;
                    continue;
                }
                let mut a = [
                    _mm256_loadu_ps(bias.as_ptr()),
                    _mm256_loadu_ps(bias.as_ptr().add(8)),
                ];
                for t in 0..TAPS {
                    let Some(i) = tap(ox, oy, t, (2, 1), m) else {
                        continue;
                    };
                    let c = consts.as_ptr().add(t * STEM);
                    a[0] = _mm256_add_ps(a[0], _mm256_loadu_ps(c));
                    a[1] = _mm256_add_ps(a[1], _mm256_loadu_ps(c.add(8)));
                    let px = m.data.as_ptr().add(i * MEANS);
                    let wt = fs.w.as_ptr().add(t * MEANS * STEM);
                    for ci in 0..MEANS {
                        let b = _mm256_set1_ps(*px.add(ci));
                        a[0] = _mm256_fmadd_ps(b, _mm256_loadu_ps(wt.add(ci * STEM)), a[0]);
                        a[1] = _mm256_fmadd_ps(b, _mm256_loadu_ps(wt.add(ci * STEM + 8)), a[1]);
                    }
                }
                let o = out.data.as_mut_ptr().add((oy * out.w + ox) * STEM);
                _mm256_storeu_ps(o, _mm256_max_ps(a[0], _mm256_setzero_ps()));
                _mm256_storeu_ps(o.add(8), _mm256_max_ps(a[1], _mm256_setzero_ps()));
                ox += 1;
            }
        }
    }

    /// Depthwise 3x3 on `8 * V` channels (stride, dilation; padding = dilation), then
    /// pointwise to WIDTH (32), bias, ReLU.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn separable<const V: usize>(
        x: &Map,
        step: (usize, usize),
        st: &FoldedStage,
        out: &mut Map,
    ) {
        let c = 8 * V;
        super::check_separable(x, st, out, c);
        const P: usize = POINTWISE_PIXELS;
        // The depthwise results of P pixels (one past the row's end keeps an earlier pixel's,
        // or zeros, and its output is not stored).
        let mut mid = [[0f32; WIDTH]; P];
        for oy in 0..out.h {
            for ox in (0..out.w).step_by(P) {
                // SAFETY (every load and store below): bounded by the asserts above as in
                // `stem`: tap pixel i < x.w * x.h; depthwise taps t * c + 8 * v + 8 <= 9 * c;
                // `mid` rows hold c <= WIDTH values; pointwise rows ci * WIDTH + 32 <=
                // c * WIDTH; output pixel (oy * out.w + ox + p) * WIDTH + WIDTH <=
                // out.data.len() for ox + p < out.w.
                for (p, mid) in mid.iter_mut().enumerate().take(out.w - ox) {
                    let mut m = [_mm256_setzero_ps(); V];
                    for t in 0..9 {
                        let Some(i) = tap(ox + p, oy, t, step, x) else {
                            continue;
                        };
                        let px = x.data.as_ptr().add(i * c);
                        for (v, a) in m.iter_mut().enumerate() {
                            let k = _mm256_loadu_ps(st.dw.as_ptr().add(t * c + 8 * v));
                            *a = _mm256_fmadd_ps(_mm256_loadu_ps(px.add(8 * v)), k, *a);
                        }
                    }
                    for (v, a) in m.iter().enumerate() {
                        _mm256_storeu_ps(mid.as_mut_ptr().add(8 * v), *a);
                    }
                }
                let mut acc = [[_mm256_setzero_ps(); WIDTH / 8]; P];
                for a in acc.iter_mut() {
                    for (v, a) in a.iter_mut().enumerate() {
                        *a = _mm256_loadu_ps(st.bias.as_ptr().add(8 * v));
                    }
                }
                for ci in 0..c {
                    let row = st.pw.as_ptr().add(ci * WIDTH);
                    let w = [
                        _mm256_loadu_ps(row),
                        _mm256_loadu_ps(row.add(8)),
                        _mm256_loadu_ps(row.add(16)),
                        _mm256_loadu_ps(row.add(24)),
                    ];
                    for (a, mid) in acc.iter_mut().zip(&mid) {
                        let b = _mm256_set1_ps(mid[ci]);
                        for (a, w) in a.iter_mut().zip(w) {
                            *a = _mm256_fmadd_ps(b, w, *a);
                        }
                    }
                }
                for (p, a) in acc.iter().enumerate().take(out.w - ox) {
                    let o = out.data.as_mut_ptr().add((oy * out.w + ox + p) * WIDTH);
                    for (v, a) in a.iter().enumerate() {
                        _mm256_storeu_ps(o.add(8 * v), _mm256_max_ps(*a, _mm256_setzero_ps()));
                    }
                }
            }
        }
    }
}

/// The same layers with AVX-512F kernels: a stem output's 16 channels, or half of a stage's
/// 32, in one register, so each weight load and fused multiply-add covers twice the
/// channels of [`avx2`]'s. Every output lane takes the same operations in the same order as
/// there (fused multiply-adds from the same start, taps and planes in the same order, the
/// same stem pixels through the interior path), so the two give the same bits and a model's
/// threshold chosen with one holds with the other (proptest
/// `every_kernel_set_computes_the_reference_network`).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{avx2, interior, tap, FrameStem, Map, MEANS, STEM, TAPS, WIDTH};
    use crate::vision::net::FoldedStage;

    // A stem output is one register; a stage's output two.
    const _: () = assert!(STEM == 16 && WIDTH == 32);

    /// Pointwise outputs computed together, sharing each weight load (4 x 2 accumulators).
    const POINTWISE_PIXELS: usize = 8;

    /// `P` stem outputs from output pixel `o0` on, all taps inside (as `avx2`'s
    /// `stem_interior`, one register per output).
    ///
    /// # Safety
    /// The CPU has AVX-512F; `k` holds `9 * m.c * STEM` weights and `start` `STEM` values;
    /// [`interior::<P>`] returned `first` for output `o0`'s pixel, and `o0 + P - 1` is an
    /// output of `out` (`out.c == STEM`).
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn stem_interior<const P: usize>(
        m: &Map,
        k: &[f32],
        start: &[f32],
        out: &mut Map,
        first: usize,
        o0: usize,
    ) {
        let cin = m.c;
        // SAFETY: every tap pixel first + 2p + tx + ty * m.w is inside m (`interior`), the
        // weights (t * cin + ci) * STEM + 16 <= 9 * cin * STEM, and the outputs o0 + p < P
        // past o0 are inside out.
        let mut acc = [_mm512_loadu_ps(start.as_ptr()); P];
        for t in 0..TAPS {
            let px = m.data.as_ptr().add((first + t % 3 + (t / 3) * m.w) * cin);
            let kt = k.as_ptr().add(t * cin * STEM);
            for ci in 0..cin {
                let kv = _mm512_loadu_ps(kt.add(ci * STEM));
                for (p, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_ps(_mm512_set1_ps(*px.add(2 * p * cin + ci)), kv, *a);
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            let o = out.data.as_mut_ptr().add((o0 + p) * STEM);
            _mm512_storeu_ps(o, _mm512_max_ps(*a, _mm512_setzero_ps()));
        }
    }

    /// `avx2::stem_folded` in AVX-512. Its interior groups of `avx2::STEM_PIXELS` outputs are
    /// taken two at a time where both are interior, so the same outputs go through the
    /// interior path (which starts from the row's summed tap constants) and the same through
    /// the per-output one: `interior::<2P>(ox)` holds exactly when `interior::<P>` holds at
    /// `ox` and at `ox + P`.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn stem_folded(m: &Map, fs: &FrameStem, bias: &[f32], out: &mut Map) {
        const P: usize = avx2::STEM_PIXELS;
        super::check_stem_folded(m, fs, bias, out);
        let mut consts = [0f32; TAPS * STEM];
        let mut all = [0f32; STEM];
        for oy in 0..out.h {
            fs.row_constants(oy, m.h, bias, &mut consts, &mut all);
            let mut ox = 0;
            while ox < out.w {
                let o0 = oy * out.w + ox;
                // SAFETY (here and every load and store below): the asserts above bound each
                // offset as in `avx2::stem_folded`; `interior` checked all 9 taps of the
                // outputs it admits, and the other taps come from `tap`.
                if let Some(first) = interior::<{ 2 * P }>(ox, oy, (2, 1), m, out.w) {
                    stem_interior::<{ 2 * P }>(m, &fs.w, &all, out, first, o0);
                    ox += 2 * P;
                    continue;
                }
                if let Some(first) = interior::<P>(ox, oy, (2, 1), m, out.w) {
                    stem_interior::<P>(m, &fs.w, &all, out, first, o0);
                    ox += P;
                    continue;
                }
                let mut a = _mm512_loadu_ps(bias.as_ptr());
                for t in 0..TAPS {
                    let Some(i) = tap(ox, oy, t, (2, 1), m) else {
                        continue;
                    };
                    a = _mm512_add_ps(a, _mm512_loadu_ps(consts.as_ptr().add(t * STEM)));
                    let px = m.data.as_ptr().add(i * MEANS);
                    let wt = fs.w.as_ptr().add(t * MEANS * STEM);
                    for ci in 0..MEANS {
                        let b = _mm512_set1_ps(*px.add(ci));
                        a = _mm512_fmadd_ps(b, _mm512_loadu_ps(wt.add(ci * STEM)), a);
                    }
                }
                let o = out.data.as_mut_ptr().add(o0 * STEM);
                _mm512_storeu_ps(o, _mm512_max_ps(a, _mm512_setzero_ps()));
                ox += 1;
            }
        }
    }

    /// `avx2::separable` in AVX-512: depthwise 3x3 on `16 * V` channels (stride, dilation;
    /// padding = dilation), then pointwise to WIDTH (32), bias, ReLU.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn separable<const V: usize>(
        x: &Map,
        step: (usize, usize),
        st: &FoldedStage,
        out: &mut Map,
    ) {
        let c = 16 * V;
        super::check_separable(x, st, out, c);
        const P: usize = POINTWISE_PIXELS;
        // The depthwise results of P pixels (past the row's end an earlier pixel's, or
        // zeros, whose outputs are not stored).
        let mut mid = [[0f32; WIDTH]; P];
        for oy in 0..out.h {
            for ox in (0..out.w).step_by(P) {
                // SAFETY (every load and store below): bounded by the asserts above as in
                // `avx2::separable`: tap pixel i < x.w * x.h; depthwise taps
                // t * c + 16 * v + 16 <= 9 * c; `mid` rows hold c <= WIDTH values; pointwise
                // rows ci * WIDTH + 32 <= c * WIDTH; output pixel
                // (oy * out.w + ox + p) * WIDTH + WIDTH <= out.data.len() for ox + p < out.w.
                // The P pixels' depthwise sums advance together, tap by tap (each pixel's
                // in tap order still): one pixel's V chains alone would wait on the
                // multiply-add latency.
                let live = P.min(out.w - ox);
                let mut m = [[_mm512_setzero_ps(); V]; P];
                for t in 0..TAPS {
                    let k: [__m512; V] = std::array::from_fn(|v| {
                        _mm512_loadu_ps(st.dw.as_ptr().add(t * c + 16 * v))
                    });
                    for (p, m) in m.iter_mut().enumerate().take(live) {
                        let Some(i) = tap(ox + p, oy, t, step, x) else {
                            continue;
                        };
                        let px = x.data.as_ptr().add(i * c);
                        for (v, a) in m.iter_mut().enumerate() {
                            *a = _mm512_fmadd_ps(_mm512_loadu_ps(px.add(16 * v)), k[v], *a);
                        }
                    }
                }
                for (mid, m) in mid.iter_mut().zip(&m).take(live) {
                    for (v, a) in m.iter().enumerate() {
                        _mm512_storeu_ps(mid.as_mut_ptr().add(16 * v), *a);
                    }
                }
                let bias = [
                    _mm512_loadu_ps(st.bias.as_ptr()),
                    _mm512_loadu_ps(st.bias.as_ptr().add(16)),
                ];
                let mut acc = [bias; P];
                for ci in 0..c {
                    let row = st.pw.as_ptr().add(ci * WIDTH);
                    let w = [_mm512_loadu_ps(row), _mm512_loadu_ps(row.add(16))];
                    for (a, mid) in acc.iter_mut().zip(&mid) {
                        let b = _mm512_set1_ps(mid[ci]);
                        a[0] = _mm512_fmadd_ps(b, w[0], a[0]);
                        a[1] = _mm512_fmadd_ps(b, w[1], a[1]);
                    }
                }
                for (p, a) in acc.iter().enumerate().take(out.w - ox) {
                    let o = out.data.as_mut_ptr().add((oy * out.w + ox + p) * WIDTH);
                    _mm512_storeu_ps(o, _mm512_max_ps(a[0], _mm512_setzero_ps()));
                    _mm512_storeu_ps(o.add(16), _mm512_max_ps(a[1], _mm512_setzero_ps()));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::net::{Layout, Net, Rng};
    use proptest::prelude::*;

    /// A network with every parameter and running statistic drawn at random (not just the
    /// initialisation, whose batch norm is the identity and so would not test the folding).
    fn random_net(seed: u64) -> Net {
        let mut rng = Rng::new(seed);
        let mut n = Net::init(seed);
        for p in &mut n.params {
            *p += (rng.unit() as f32 - 0.5) * 0.6;
        }
        for m in &mut n.running_mean {
            *m = (rng.unit() as f32 - 0.5) * 2.0;
        }
        for v in &mut n.running_var {
            *v = 0.05 + rng.unit() as f32 * 3.0;
        }
        assert_eq!(n.params.len(), Layout::len());
        n
    }

    fn rgb(seed: u64, w: usize, h: usize) -> Vec<u8> {
        let mut rng = Rng::new(seed);
        // Smooth structure plus noise, so activations are neither all zero nor all noise.
        (0..w * h * 3)
            .map(|i| {
                let (p, c) = (i / 3, i % 3);
                let (x, y) = (p % w, p / w);
                let base = 60.0 + 40.0 * c as f64 + ((x + 2 * y) % 37) as f64 * 2.0;
                (base + rng.unit() * 50.0).min(255.0) as u8
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Both passes of every kernel set equal the reference `Net::forward` (batch norm as
        /// its own step) of the frame's 7-plane input to a relative 1e-4, for frame sizes that
        /// divide evenly and ones that do not (the stem's edges, where taps fall in the
        /// padding, included): `forward` on that input, and the pipeline's `forward_tiles`,
        /// the frame folded into the stem and run on the tile means. With 2 or 3 networks
        /// (an ensemble) the reference is the mean of their maps. The AVX-512 kernels give
        /// the AVX2 kernels' bits in both passes, so a threshold chosen with one set holds
        /// with the other.
        #[test]
        fn every_kernel_set_computes_the_reference_network(
            seed in 0u64..1_000_000,
            w in 4usize..200,
            h in 4usize..140,
            members in 1usize..4,
        ) {
            let term = NetworkTerm {
                blend: 0.5,
                nets: (0..members as u64).map(|m| random_net(seed + 7919 * m)).collect(),
            };
            let img = rgb(seed ^ 1, w, h);
            let input = net::net_input(&img, w, h).expect("at least one tile");
            let want = term.forward(&input);
            let scale = want.data.iter().fold(1f32, |m, v| m.max(v.abs()));
            let mut tiles = TileMeans::default();
            prop_assert!(tiles.compute(&img, w, h));
            let mut avx2_bits = None;
            for k in Kernels::available() {
                let mut runner = NetRunner::new(&term, k);
                prop_assert_eq!(runner.kernels(), k);
                let passes = [
                    ("forward", runner.forward(&input).clone()),
                    ("forward_tiles", runner.forward_tiles(&tiles).clone()),
                ];
                let bits: Vec<Vec<u32>> = passes
                    .iter()
                    .map(|(_, m)| m.data.iter().map(|v| v.to_bits()).collect())
                    .collect();
                match k {
                    Kernels::Avx2Fma => avx2_bits = Some(bits),
                    Kernels::Avx512 => prop_assert_eq!(Some(bits), avx2_bits.clone()),
                    Kernels::Plain => {}
                }
                for (pass, got) in passes {
                    prop_assert_eq!((got.h, got.w, got.c), (want.h, want.w, want.c));
                    for (i, (g, r)) in got.data.iter().zip(&want.data).enumerate() {
                        prop_assert!(
                            (g - r).abs() <= 1e-4 * scale,
                            "{k:?} {pass} logit {i}: {g} vs {r} (scale {scale})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_runner_asked_for_vector_kernels_uses_them_only_where_the_cpu_has_them() {
        let term = NetworkTerm {
            blend: 0.5,
            nets: vec![random_net(5)],
        };
        // A set this CPU runs is kept; one it does not run becomes the fastest it does.
        let best = Kernels::detect();
        for k in [Kernels::Plain, Kernels::Avx2Fma, Kernels::Avx512] {
            let want = if k.runs_here() { k } else { best };
            assert_eq!(NetRunner::new(&term, k).kernels(), want, "{k:?}");
        }
        // `detect` and `runs_here` agree with what the CPU reports.
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
            let avx512 = avx2 && is_x86_feature_detected!("avx512f");
            assert_eq!(Kernels::Avx2Fma.runs_here(), avx2);
            assert_eq!(Kernels::Avx512.runs_here(), avx512);
            assert_eq!(
                best,
                if avx512 {
                    Kernels::Avx512
                } else if avx2 {
                    Kernels::Avx2Fma
                } else {
                    Kernels::Plain
                }
            );
        }
        assert!(Kernels::Plain.runs_here());
    }

    #[test]
    fn cell_logits_sample_the_map_at_each_block_centre_and_reuse_buffers() {
        // Two networks: the pipeline's pass through an ensemble's mean.
        let term = NetworkTerm {
            blend: 0.5,
            nets: vec![random_net(3), random_net(4)],
        };
        let (w, h) = (640, 480);
        let img = rgb(9, w, h);
        let input = net::net_input(&img, w, h).unwrap();
        let map = term.forward(&input);
        let (cols, rows) = ((w - 31) / 31 + 1, (h - 31) / 31 + 1);
        let mut want = vec![0f32; cols * rows];
        for r in 0..rows {
            for c in 0..cols {
                want[r * cols + c] = net::sample_at(&map, &input, c * 31 + 15, r * 31 + 15);
            }
        }
        let mut runner = NetRunner::new(&term, Kernels::detect());
        let mut got = vec![0f32; cols * rows];
        for _ in 0..2 {
            assert!(runner.cell_logits(&img, (w, h), (cols, rows), (31, 31), &mut got));
            for (g, r) in got.iter().zip(&want) {
                assert!((g - r).abs() <= 1e-4 * r.abs().max(1.0), "{g} vs {r}");
            }
        }
        // The same runner on a frame of another size: every buffer, the mean's too, follows.
        let (w2, h2) = (200, 150);
        let img2 = rgb(10, w2, h2);
        let input2 = net::net_input(&img2, w2, h2).unwrap();
        let map2 = term.forward(&input2);
        let (cols2, rows2) = ((w2 - 31) / 31 + 1, (h2 - 31) / 31 + 1);
        let mut got2 = vec![0f32; cols2 * rows2];
        assert!(runner.cell_logits(&img2, (w2, h2), (cols2, rows2), (31, 31), &mut got2));
        for (i, g) in got2.iter().enumerate() {
            let (r, c) = (i / cols2, i % cols2);
            let want = net::sample_at(&map2, &input2, c * 31 + 15, r * 31 + 15);
            assert!(
                (g - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{g} vs {want}"
            );
        }
        // A frame too small for one input tile, or a short buffer, is refused.
        let before = got.clone();
        assert!(!runner.cell_logits(&img[..10], (w, h), (cols, rows), (31, 31), &mut got));
        assert!(!runner.cell_logits(&img, (3, 3), (1, 1), (3, 3), &mut got));
        assert_eq!(got, before);
    }
}
