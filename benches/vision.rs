//! Criterion benches of the vision pipeline at 640x480 (the DFK 21AF04 frame), blocks 21 and
//! 31, one thread: the production `Segmenter` with every kernel set this CPU runs, next to the
//! scalar reference as the naive baseline. Throughput is in pixels. And the learned default's
//! tree walk over one frame's 300 blocks, in AVX2 lanes (`vision::fast_trees`, where the CPU
//! has it) and in scalar lanes. Throughput is in blocks.
//!
//! `cargo bench --bench vision` (add `-- --save-baseline NAME` to compare runs).

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use grassd::frame::{self, RgbImage};
use grassd::vision::classifier::Classifier;
use grassd::vision::features::{FeatureExtractor, NUM_FEATURES};
use grassd::vision::{kernels, reference, Model, Segmentation, Segmenter};

fn frame_640x480() -> RgbImage {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay/weed00.jpg");
    let img = frame::load_rgb(&p).expect("replay fixture");
    assert_eq!((img.width, img.height), (640, 480));
    img
}

fn model(block: usize) -> Model {
    let mut m = Model::thesis_default();
    m.block = block;
    m.stride = block;
    m
}

fn bench_segment(c: &mut Criterion) {
    let img = frame_640x480();
    let mut group = c.benchmark_group("vision/segment_640x480");
    group.throughput(Throughput::Elements((img.width * img.height) as u64));
    for block in [21usize, 31] {
        let m = model(block);
        for k in kernels::available() {
            let mut seg = Segmenter::with_kernels(&m, img.width, img.height, k).unwrap();
            let mut out = Segmentation::new(seg.grid());
            group.bench_function(BenchmarkId::new(k.name, format!("block{block}")), |b| {
                b.iter(|| seg.segment(img.view(), &mut out).unwrap())
            });
        }
    }
    group.finish();

    let mut group = c.benchmark_group("vision/reference_640x480");
    group.throughput(Throughput::Elements((img.width * img.height) as u64));
    group.sample_size(10);
    let m = model(31);
    group.bench_function("block31", |b| {
        b.iter(|| reference::segment(&m, img.view()).unwrap())
    });
    group.finish();
}

fn bench_trees(c: &mut Criterion) {
    let img = frame_640x480();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/models/default.json");
    let m = Model::load(&path).expect("shipped default model");
    let bc = m.classifier.expect("the default is a learned model");
    let Classifier::Trees(trees) = &bc.classifier else {
        panic!("the default model is trees");
    };
    let mut fx = FeatureExtractor::new(img.width, img.height, m.block, m.stride, bc.features)
        .expect("extractor");
    let mut x = vec![0f32; fx.output_len()];
    fx.extract(img.view(), &mut x).expect("features");
    let blocks = x.len() / NUM_FEATURES;
    let mut out = vec![0f32; blocks];
    let mut group = c.benchmark_group("vision/default_trees_300_blocks");
    group.throughput(Throughput::Elements(blocks as u64));
    group.bench_function("score_rows", |b| {
        b.iter(|| trees.score_rows(&x, NUM_FEATURES, &mut out))
    });
    group.bench_function("scalar_lanes", |b| {
        b.iter(|| trees.score_rows_scalar(&x, NUM_FEATURES, &mut out, 0..blocks))
    });
    group.finish();
}

criterion_group!(benches, bench_segment, bench_trees);
criterion_main!(benches);
