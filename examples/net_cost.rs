//! What would the depthwise-separable network of `examples/cnn_screen.py` cost in grassd?
//! (issue 7, research only: random weights, nothing is learned or scored here.)
//!
//! The sixth accuracy round found that averaging the trees with a small convolutional network
//! lifts pooled out-of-fold obstacle recall from 0.728 to ~0.75. Before building it, this
//! times its forward pass the way grassd would run it: one 640x480 RGB frame, one thread,
//! batch norm folded into the weights (so every layer is a convolution, a bias and a ReLU),
//! activations channels-last so the inner loops run over contiguous channels and vectorise
//! (AVX2 + FMA when the CPU has them, chosen at runtime like `vision::kernels`).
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
//! Measured 2026-12-18 on this project's 2-vCPU machine, `--frames 3000`, four runs: 10.4 M
//! multiply-adds, median 0.80-0.83 ms with AVX2 + FMA (1.15-1.20 ms baseline x86-64); with
//! `--stem 8` 7.6 M, 0.68-0.71 ms. The vision step itself takes 0.45 ms, so the two together
//! exceed the 1 ms budget.
use std::time::Instant;

const W: usize = 640;
const H: usize = 480;
const WIDTH: usize = 32;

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
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn separable<const C: usize>(
    x: &[f32],
    w: usize,
    h: usize,
    stride: usize,
    d: usize,
    dw: &[f32],
    pw: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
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
    let (dw, pw, b) = (&net.dw[0], &net.pw[0], &net.pw_b[0]);
    separable::<S>(&s.stem, w4 / 2, h4 / 2, 2, 1, dw, pw, b, &mut s.a);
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
    for (i, d) in [2, 4, 8].into_iter().enumerate() {
        let l = i + 1;
        separable::<WIDTH>(
            &s.a,
            w16,
            h16,
            1,
            d,
            &net.dw[l],
            &net.pw[l],
            &net.pw_b[l],
            &mut s.b,
        );
        std::mem::swap(&mut s.a, &mut s.b);
    }
    for (p, l) in s.a.chunks_exact(WIDTH).zip(s.logit.iter_mut()) {
        *l = net.head[WIDTH] + p.iter().zip(&net.head).map(|(a, b)| a * b).sum::<f32>();
    }
    // Bilinear sample of the 1/16 logit map at each block's centre.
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

/// The same code compiled for AVX2 + FMA (the kernels are inlined into it).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
unsafe fn forward_avx2(net: &Net, rgb: &[u8], s: &mut Scratch) {
    forward(net, rgb, s)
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
                    forward_avx2(&net, &rgb, &mut s)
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
