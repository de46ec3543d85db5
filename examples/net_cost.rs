//! What would the depthwise-separable network of `examples/cnn_screen.py` cost in grassd?
//! (issue 7, research only: random weights, nothing is learned or scored here.)
//!
//! The sixth accuracy round found that averaging the trees with a small convolutional network
//! lifts pooled out-of-fold obstacle recall from 0.728 to ~0.75. Before building it, this
//! times its forward pass the way grassd would run it: one 640x480 RGB frame, one thread,
//! batch norm folded into the weights (so every layer is a convolution, a bias and a ReLU),
//! activations channels-last. Two versions: plain loops over contiguous channels (compiled for
//! baseline x86-64) and explicit AVX2 + FMA kernels that keep each output pixel's accumulators
//! in registers (used when the CPU has them, chosen at runtime like `vision::kernels`).
//!
//! Layers (as in the script): the frame at 1/4 (160x120 area means; 7 planes: RGB normalised
//! by the frame's mean and std + 1, RGB / 255, the row), a 3x3 stride-2 stem to `stem`
//! channels (80x60), a depthwise 3x3 stride 2 (40x30) and pointwise to 32, three depthwise
//! 3x3 dilated 2, 4, 8 each with a pointwise 32 -> 32, a 1x1 to one logit per 16x16 pixels,
//! and a bilinear sample at each 31x31 block's centre (20x15 blocks).
//!
//! ```text
//! cargo run --release --example net_cost -- [--stem 16] [--frames 2000]
//! ```
//! Measured 2026-12-18 on this project's 2-vCPU machine, `--frames 3000`: 10.4 M
//! multiply-adds; explicit AVX2 + FMA kernels (accumulators in registers) median 0.55-0.58 ms
//! in five runs, of which 0.14 ms is the scalar 1/4-scale input; the same loops left to the
//! autovectoriser 0.80-0.83 ms, baseline x86-64 1.13-1.20 ms; `--stem 8` (7.6 M) 0.55 ms. The
//! vision step itself takes 0.45 ms: together ~1.0 ms, at the 1 ms budget, so a port needs the
//! input taken from the pixels the block pass already reads (or vectorised) to fit.
use std::time::Instant;

const W: usize = 640;
const H: usize = 480;
const WIDTH: usize = 32;
/// The stages after the first, with their dilations.
const DILATED: [(usize, usize); 3] = [(1, 2), (2, 4), (3, 8)];

struct Net {
    stem: usize,
    stem_w: Vec<f32>, // [9 taps][7 in][stem out]
    stem_b: Vec<f32>,
    dw: [Vec<f32>; 4], // [9 taps][channels]
    pw: [Vec<f32>; 4], // [in][32 out]
    pw_b: [Vec<f32>; 4],
    head: Vec<f32>,
}

fn random(n: usize, seed: &mut u64, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * scale
        })
        .collect()
}

impl Net {
    fn new(stem: usize) -> Net {
        let mut s = 1;
        let ins = [stem, WIDTH, WIDTH, WIDTH];
        Net {
            stem,
            stem_w: random(9 * 7 * stem, &mut s, 0.3),
            stem_b: random(stem, &mut s, 0.1),
            dw: ins.map(|c| random(9 * c, &mut s, 0.5)),
            pw: ins.map(|c| random(c * WIDTH, &mut s, 0.3)),
            pw_b: ins.map(|_| random(WIDTH, &mut s, 0.1)),
            head: random(WIDTH + 1, &mut s, 0.3),
        }
    }
}

/// One separable stage's weights: depthwise taps, pointwise matrix, biases.
#[derive(Clone, Copy)]
struct Stage<'a> {
    dw: &'a [f32],
    pw: &'a [f32],
    bias: &'a [f32],
}

/// How a separable stage samples its input.
#[derive(Clone, Copy)]
struct Step {
    stride: usize,
    dilation: usize,
}

impl Net {
    fn stage(&self, i: usize) -> Stage<'_> {
        Stage {
            dw: &self.dw[i],
            pw: &self.pw[i],
            bias: &self.pw_b[i],
        }
    }
}

struct Scratch {
    input: Vec<f32>,
    stem: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    logit: Vec<f32>,
    blocks: Vec<f32>,
}

/// 1/4-scale planes, channels-last.
#[inline(always)]
fn prepare(rgb: &[u8], out: &mut [f32]) {
    let (w4, h4) = (W / 4, H / 4);
    let mut sum = [0f32; 3];
    let mut sq = [0f32; 3];
    for y in 0..h4 {
        for x in 0..w4 {
            let mut acc = [0u32; 3];
            for dy in 0..4 {
                let row = &rgb[((4 * y + dy) * W + 4 * x) * 3..][..12];
                for px in row.chunks_exact(3) {
                    acc[0] += px[0] as u32;
                    acc[1] += px[1] as u32;
                    acc[2] += px[2] as u32;
                }
            }
            let o = &mut out[(y * w4 + x) * 7..][..7];
            for c in 0..3 {
                let v = acc[c] as f32 / 16.0;
                o[3 + c] = v;
                sum[c] += v;
                sq[c] += v * v;
            }
            o[6] = y as f32 / (h4 - 1) as f32;
        }
    }
    let n = (w4 * h4) as f32;
    let mean = sum.map(|s| s / n);
    let inv = [0, 1, 2].map(|c| 1.0 / ((sq[c] / n - mean[c] * mean[c]).max(0.0).sqrt() + 1.0));
    for o in out.chunks_exact_mut(7) {
        for c in 0..3 {
            o[c] = (o[3 + c] - mean[c]) * inv[c];
            o[3 + c] *= 1.0 / 255.0;
        }
    }
}

/// `o += x · w`, `w` laid out `[CIN][COUT]`.
#[inline(always)]
fn mat_vec<const CIN: usize, const COUT: usize>(o: &mut [f32; COUT], x: &[f32; CIN], w: &[f32]) {
    for ci in 0..CIN {
        let t: &[f32; COUT] = w[ci * COUT..][..COUT].try_into().unwrap();
        for co in 0..COUT {
            o[co] += x[ci] * t[co];
        }
    }
}

/// Writes ReLU(`o`) to pixel `p` of a channels-last map.
#[inline(always)]
fn store_relu<const N: usize>(out: &mut [f32], p: usize, o: &[f32; N]) {
    for (d, v) in out[p * N..][..N].iter_mut().zip(o) {
        *d = v.max(0.0);
    }
}

/// The input pixel that 3x3 tap (ky, kx) of output pixel (ox, oy) reads at this stride and
/// dilation (padding = dilation), or `None` in the padding.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tap(
    ox: usize,
    oy: usize,
    kx: usize,
    ky: usize,
    stride: usize,
    d: usize,
    w: usize,
    h: usize,
) -> Option<usize> {
    let ix = (stride * ox + d * kx).checked_sub(d)?;
    let iy = (stride * oy + d * ky).checked_sub(d)?;
    (ix < w && iy < h).then_some(iy * w + ix)
}

/// Dense 3x3, stride 2, padding 1, `CIN` -> `COUT`, then ReLU. Channel counts are constants
/// so the inner loops unroll into whole vector registers.
#[inline(always)]
fn conv3x3_s2<const CIN: usize, const COUT: usize>(
    x: &[f32],
    w: usize,
    h: usize,
    k: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let (wo, ho) = (w / 2, h / 2);
    let bias: &[f32; COUT] = bias.try_into().expect("COUT biases");
    for oy in 0..ho {
        for ox in 0..wo {
            let mut o = *bias;
            for t in 0..9 {
                if let Some(i) = tap(ox, oy, t % 3, t / 3, 2, 1, w, h) {
                    let px: &[f32; CIN] = x[i * CIN..][..CIN].try_into().unwrap();
                    mat_vec(&mut o, px, &k[t * CIN * COUT..][..CIN * COUT]);
                }
            }
            store_relu(out, oy * wo + ox, &o);
        }
    }
}

/// Depthwise 3x3 (stride 1 or 2, dilation d, padding d) on `C` channels, then pointwise to
/// WIDTH with ReLU.
#[inline(always)]
fn separable<const C: usize>(
    x: &[f32],
    (w, h): (usize, usize),
    at: Step,
    st: Stage,
    out: &mut [f32],
) {
    let (stride, d, dw, pw, bias) = (at.stride, at.dilation, st.dw, st.pw, st.bias);
    let (wo, ho) = (w / stride, h / stride);
    let bias: &[f32; WIDTH] = bias.try_into().expect("WIDTH biases");
    for oy in 0..ho {
        for ox in 0..wo {
            let mut m = [0f32; C];
            for t in 0..9 {
                if let Some(i) = tap(ox, oy, t % 3, t / 3, stride, d, w, h) {
                    let px: &[f32; C] = x[i * C..][..C].try_into().unwrap();
                    for ((acc, v), k) in m.iter_mut().zip(px).zip(&dw[t * C..][..C]) {
                        *acc += v * k;
                    }
                }
            }
            let mut o = *bias;
            mat_vec(&mut o, &m, pw);
            store_relu(out, oy * wo + ox, &o);
        }
    }
}

/// The stem and the first (stride-2) separable stage, for `S` stem channels.
#[inline(always)]
fn stem_stage<const S: usize>(net: &Net, s: &mut Scratch) {
    let (w4, h4) = (W / 4, H / 4);
    conv3x3_s2::<7, S>(&s.input, w4, h4, &net.stem_w, &net.stem_b, &mut s.stem);
    let down = Step {
        stride: 2,
        dilation: 1,
    };
    separable::<S>(&s.stem, (w4 / 2, h4 / 2), down, net.stage(0), &mut s.a);
}

#[inline(always)]
fn forward(net: &Net, rgb: &[u8], s: &mut Scratch) {
    prepare(rgb, &mut s.input);
    let (w16, h16) = (W / 16, H / 16);
    if net.stem == 8 {
        stem_stage::<8>(net, s);
    } else {
        stem_stage::<16>(net, s);
    }
    for (l, dilation) in DILATED {
        let at = Step {
            stride: 1,
            dilation,
        };
        separable::<WIDTH>(&s.a, (w16, h16), at, net.stage(l), &mut s.b);
        std::mem::swap(&mut s.a, &mut s.b);
    }
    head_and_blocks(net, s);
}

/// The 1x1 head, then a bilinear sample of the 1/16 logit map at each block's centre.
#[inline(always)]
fn head_and_blocks(net: &Net, s: &mut Scratch) {
    let (w16, h16) = (W / 16, H / 16);
    for (p, l) in s.a.chunks_exact(WIDTH).zip(s.logit.iter_mut()) {
        *l = net.head[WIDTH] + p.iter().zip(&net.head).map(|(a, b)| a * b).sum::<f32>();
    }
    let (cols, rows) = ((W - 31) / 31 + 1, (H - 31) / 31 + 1);
    for r in 0..rows {
        for c in 0..cols {
            let fx = ((c * 31 + 15) as f32 + 0.5) / 16.0 - 0.5;
            let fy = ((r * 31 + 15) as f32 + 0.5) / 16.0 - 0.5;
            let (x0, y0) = (fx.floor().max(0.0) as usize, fy.floor().max(0.0) as usize);
            let (x1, y1) = ((x0 + 1).min(w16 - 1), (y0 + 1).min(h16 - 1));
            let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
            let at = |x: usize, y: usize| s.logit[y * w16 + x];
            s.blocks[r * cols + c] = (1.0 - ay) * ((1.0 - ax) * at(x0, y0) + ax * at(x1, y0))
                + ay * ((1.0 - ax) * at(x0, y1) + ax * at(x1, y1));
        }
    }
}

/// The same layers with explicit AVX2 + FMA kernels: per output pixel every accumulator
/// stays in a register (8 channels each) across all taps.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{head_and_blocks, prepare, tap, Net, Scratch, Stage, Step, DILATED, H, W, WIDTH};

    /// Dense 3x3, stride 2, padding 1, `CIN` -> `8 * V` channels, then ReLU.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn conv3x3_s2<const CIN: usize, const V: usize>(
        x: &[f32],
        (w, h): (usize, usize),
        k: &[f32],
        bias: &[f32],
        out: &mut [f32],
    ) {
        let cout = 8 * V;
        let (wo, ho) = (w / 2, h / 2);
        assert!(x.len() >= w * h * CIN && k.len() >= 9 * CIN * cout && bias.len() >= cout);
        assert!(out.len() >= wo * ho * cout);
        for oy in 0..ho {
            for ox in 0..wo {
                // SAFETY (every load and store below): the asserts above bound each offset:
                // bias < cout, tap pixel i < w * h so i * CIN + ci < x.len(), kernel
                // (t * CIN + ci) * cout + 8 * v + 8 <= 9 * CIN * cout, output pixel
                // (oy * wo + ox) * cout + cout <= wo * ho * cout.
                let mut acc = [_mm256_setzero_ps(); V];
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_loadu_ps(bias.as_ptr().add(8 * v));
                }
                for t in 0..9 {
                    let Some(i) = tap(ox, oy, t % 3, t / 3, 2, 1, w, h) else {
                        continue;
                    };
                    let px = x.as_ptr().add(i * CIN);
                    let kt = k.as_ptr().add(t * CIN * cout);
                    for ci in 0..CIN {
                        let b = _mm256_set1_ps(*px.add(ci));
                        for (v, a) in acc.iter_mut().enumerate() {
                            let kv = _mm256_loadu_ps(kt.add(ci * cout + 8 * v));
                            *a = _mm256_fmadd_ps(b, kv, *a);
                        }
                    }
                }
                let o = out.as_mut_ptr().add((oy * wo + ox) * cout);
                for (v, a) in acc.iter().enumerate() {
                    _mm256_storeu_ps(o.add(8 * v), _mm256_max_ps(*a, _mm256_setzero_ps()));
                }
            }
        }
    }

    /// Depthwise 3x3 (stride, dilation d, padding d) on `8 * V` channels, then pointwise to
    /// WIDTH (32) with ReLU.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn separable<const V: usize>(
        x: &[f32],
        (w, h): (usize, usize),
        at: Step,
        st: Stage,
        out: &mut [f32],
    ) {
        let (stride, d, dw, pw, bias) = (at.stride, at.dilation, st.dw, st.pw, st.bias);
        let c = 8 * V;
        let (wo, ho) = (w / stride, h / stride);
        assert!(c <= WIDTH && x.len() >= w * h * c && dw.len() >= 9 * c);
        assert!(pw.len() >= c * WIDTH && bias.len() >= WIDTH && out.len() >= wo * ho * WIDTH);
        let mut mid = [0f32; WIDTH];
        for oy in 0..ho {
            for ox in 0..wo {
                // SAFETY (every load and store below): bounded by the asserts above as in
                // `conv3x3_s2`: tap pixel i < w * h, depthwise taps t * c + 8 * v + 8 <= 9 * c,
                // `mid` holds c <= WIDTH values, pointwise rows ci * WIDTH + 32 <= c * WIDTH,
                // output pixel (oy * wo + ox) * WIDTH + WIDTH <= wo * ho * WIDTH.
                let mut m = [_mm256_setzero_ps(); V];
                for t in 0..9 {
                    let Some(i) = tap(ox, oy, t % 3, t / 3, stride, d, w, h) else {
                        continue;
                    };
                    let px = x.as_ptr().add(i * c);
                    for (v, a) in m.iter_mut().enumerate() {
                        let k = _mm256_loadu_ps(dw.as_ptr().add(t * c + 8 * v));
                        *a = _mm256_fmadd_ps(_mm256_loadu_ps(px.add(8 * v)), k, *a);
                    }
                }
                for (v, a) in m.iter().enumerate() {
                    _mm256_storeu_ps(mid.as_mut_ptr().add(8 * v), *a);
                }
                let mut acc = [_mm256_setzero_ps(); WIDTH / 8];
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_loadu_ps(bias.as_ptr().add(8 * v));
                }
                for (ci, &mv) in mid[..c].iter().enumerate() {
                    let b = _mm256_set1_ps(mv);
                    let row = pw.as_ptr().add(ci * WIDTH);
                    for (v, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_fmadd_ps(b, _mm256_loadu_ps(row.add(8 * v)), *a);
                    }
                }
                let o = out.as_mut_ptr().add((oy * wo + ox) * WIDTH);
                for (v, a) in acc.iter().enumerate() {
                    _mm256_storeu_ps(o.add(8 * v), _mm256_max_ps(*a, _mm256_setzero_ps()));
                }
            }
        }
    }

    /// [`super::forward`] with these kernels (the input, head and block sampling are shared).
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn forward(net: &Net, rgb: &[u8], s: &mut Scratch) {
        let (w4, h4) = (W / 4, H / 4);
        prepare(rgb, &mut s.input);
        let (sw, sb) = (&net.stem_w, &net.stem_b);
        let down = Step {
            stride: 2,
            dilation: 1,
        };
        // SAFETY (the kernel calls): AVX2 and FMA, this function's own contract.
        if net.stem == 8 {
            conv3x3_s2::<7, 1>(&s.input, (w4, h4), sw, sb, &mut s.stem);
            separable::<1>(&s.stem, (w4 / 2, h4 / 2), down, net.stage(0), &mut s.a);
        } else {
            conv3x3_s2::<7, 2>(&s.input, (w4, h4), sw, sb, &mut s.stem);
            separable::<2>(&s.stem, (w4 / 2, h4 / 2), down, net.stage(0), &mut s.a);
        }
        for (l, dilation) in DILATED {
            let at = Step {
                stride: 1,
                dilation,
            };
            separable::<4>(&s.a, (W / 16, H / 16), at, net.stage(l), &mut s.b);
            std::mem::swap(&mut s.a, &mut s.b);
        }
        head_and_blocks(net, s);
    }
}

fn main() {
    let mut stem = 16;
    let mut frames = 2000;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let v: usize = args
            .next()
            .and_then(|v| v.parse().ok())
            .expect("a number after the flag");
        match a.as_str() {
            "--stem" => stem = v,
            "--frames" => frames = v,
            _ => panic!("unknown flag {a}"),
        }
    }
    assert!(stem == 8 || stem == 16, "--stem 8 or 16");
    let net = Net::new(stem);
    let mut seed = 7;
    let rgb: Vec<u8> = random(W * H * 3, &mut seed, 1.0)
        .iter()
        .map(|v| ((v + 0.5) * 255.0) as u8)
        .collect();
    let mut s = Scratch {
        input: vec![0.0; W / 4 * H / 4 * 7],
        stem: vec![0.0; W / 8 * H / 8 * stem],
        a: vec![0.0; W / 16 * H / 16 * WIDTH],
        b: vec![0.0; W / 16 * H / 16 * WIDTH],
        logit: vec![0.0; W / 16 * H / 16],
        blocks: vec![0.0; 20 * 15],
    };
    #[cfg(target_arch = "x86_64")]
    let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    let avx2 = false;
    let macs = (W / 8 * H / 8) * 9 * 7 * stem
        + (W / 16 * H / 16) * (9 * stem + stem * WIDTH)
        + 3 * (W / 16 * H / 16) * (9 * WIDTH + WIDTH * WIDTH)
        + (W / 16 * H / 16) * WIDTH;
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // The two versions must compute the same network (up to FMA rounding).
        forward(&net, &rgb, &mut s);
        let scalar = s.blocks.clone();
        // SAFETY: AVX2 and FMA were detected on this CPU above.
        #[allow(unsafe_code)]
        unsafe {
            avx2::forward(&net, &rgb, &mut s)
        };
        let diff = scalar
            .iter()
            .zip(&s.blocks)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let scale = scalar.iter().map(|v| v.abs()).fold(0f32, f32::max);
        println!("block logits, AVX2 against plain loops: max difference {diff:.2e} (largest logit {scale:.3})");
        assert!(diff <= 1e-4 * scale.max(1.0), "the AVX2 kernels disagree");
    }
    let mut prep = Vec::with_capacity(frames);
    for _ in 0..frames {
        let t = Instant::now();
        prepare(&rgb, &mut s.input);
        prep.push(t.elapsed().as_secs_f64() * 1e3);
    }
    prep.sort_by(f64::total_cmp);
    println!(
        "of which the 1/4-scale input alone (scalar): median {:.3} ms",
        prep[frames / 2]
    );
    for vector in [false, true] {
        if vector && !avx2 {
            continue;
        }
        let mut times = Vec::with_capacity(frames);
        for _ in 0..frames {
            let t = Instant::now();
            if vector {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: AVX2 and FMA were detected on this CPU just above.
                #[allow(unsafe_code)]
                unsafe {
                    avx2::forward(&net, &rgb, &mut s)
                };
            } else {
                forward(&net, &rgb, &mut s);
            }
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "stem {stem}, {:.1} M MACs, {}: median {:.3} ms, min {:.3} ms per 640x480 frame over {frames} frames (checksum {:.3})",
            macs as f64 / 1e6,
            if vector { "AVX2 + FMA" } else { "baseline x86-64" },
            times[frames / 2],
            times[0],
            s.blocks.iter().sum::<f32>()
        );
    }
}
