//! What does the frame network (`vision::net`, issue 7) cost per frame in grassd?
//!
//! Times the pipeline's inference pass ([`grassd::vision::net_infer::NetRunner`]: batch norm
//! folded, buffers kept between frames) on one 640x480 RGB frame, one thread, with a network
//! whose weights and batch-norm statistics are random (cost does not depend on what was
//! learned), for every kernel set this CPU runs, and the 1/4-scale tile means alone (the
//! input as the pipeline takes it, folded into the stem). The whole
//! vision step with a trained network is `grassd bench vision --model MODEL`.
//!
//! ```text
//! cargo run --release --example net_cost -- [--frames 2000] [--members N]
//! ```
//! Measured 2026-12-18 on this project's 2-vCPU machine, `--frames 3000`, before this pass
//! moved into the library (same kernels, fixed 640x480): 10.4 M multiply-adds; AVX2 + FMA
//! median 0.55-0.58 ms in five runs, of which 0.14 ms is the scalar 1/4-scale input; the
//! plain loops 0.80-0.83 ms. The library pass, later the same day on a host ~2.5x slower (the
//! trees' vision step 1.42 ms there against its usual 0.45-0.47): AVX2 + FMA 1.36 ms,
//! plain 2.71 ms, the input 0.49 ms. 2026-12-24, a fast day (`trees.json`'s vision step
//! 0.34 ms): AVX2 + FMA 0.44 ms, the input 0.124 ms; after the kernels shared weight loads
//! between neighbouring pixels and the input was built for AVX2 (the same bits): 0.30-0.31
//! ms, the input 0.074-0.080 ms, plain 0.70-0.78 ms (three runs each). Then the stem on the
//! tile means with the frame folded in (no 7-plane input): 0.30-0.36 ms on a busy host, the
//! tile means 0.076-0.096 ms (min 0.062-0.069); `grassd bench vision`, interleaved with the
//! build before it, is the cleaner comparison (README, Measured numbers). With `--members 2`
//! (the default's two networks, tenth round; under load from a training run): 0.396 ms
//! against 0.233 ms with one, the tile means shared.
use std::time::Instant;

use grassd::vision::net::{self, Net, NetworkTerm, Rng};
use grassd::vision::net_infer::{Kernels, NetRunner};

const W: usize = 640;
const H: usize = 480;

fn median_ms(frames: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut times: Vec<f64> = (0..frames)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    (times[frames / 2], times[0])
}

fn main() {
    let (mut frames, mut members) = (2000, 1);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match (a.as_str(), args.next().and_then(|v| v.parse().ok())) {
            ("--frames", Some(v)) if v > 0 => frames = v,
            ("--members", Some(v)) if v > 0 => members = v,
            _ => {
                eprintln!("usage: net_cost [--frames N] [--members N]");
                std::process::exit(2);
            }
        }
    }
    let mut rng = Rng::new(7);
    // `members` networks averaged (an ensemble), each from its own seed.
    let nets = (0..members as u64)
        .map(|m| {
            let mut n = Net::init(7 + m);
            n.running_mean
                .iter_mut()
                .for_each(|v| *v = rng.unit() as f32 - 0.5);
            n.running_var
                .iter_mut()
                .for_each(|v| *v = 0.5 + rng.unit() as f32);
            n
        })
        .collect();
    let term = NetworkTerm { blend: 0.5, nets };
    let rgb: Vec<u8> = (0..W * H * 3).map(|_| rng.below(256) as u8).collect();
    let (cols, rows) = ((W - 31) / 31 + 1, (H - 31) / 31 + 1);
    let mut logits = vec![0f32; cols * rows];

    // The input as the pipeline takes it: the tile means, which the stem's weights fold in.
    let mut tiles = net::TileMeans::default();
    let (med, min) = median_ms(frames, || {
        tiles.compute(&rgb, W, H);
    });
    println!("the 1/4-scale tile means alone: median {med:.3} ms, min {min:.3} ms");
    for k in Kernels::available() {
        let mut runner = NetRunner::new(&term, k);
        let (med, min) = median_ms(frames, || {
            runner.cell_logits(&rgb, (W, H), (cols, rows), (31, 31), &mut logits);
        });
        println!(
            "{k:?}: median {med:.3} ms, min {min:.3} ms per 640x480 frame over {frames} frames, {members} network(s), input included (checksum {:.3})",
            logits.iter().sum::<f32>()
        );
    }
}
