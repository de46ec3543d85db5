//! A small convolutional network that sees the whole frame, and its trainer (issue 7).
//!
//! Six accuracy rounds found that every block-statistics classifier hits the same ceiling on
//! ycor-dev, and that the one thing that moves it is averaging the trees with a network whose
//! receptive field covers most of the frame (`examples/cnn_screen.py`, PyTorch: pooled
//! out-of-fold obstacle recall 0.728 → 0.746–0.756). This module is that network, written out
//! so `grassd` can train and run it without a deep-learning framework: 5 921 weights, ~10 M
//! multiply-adds per 640x480 frame.
//!
//! Shape (as the script's `--separable --width 16`, MobileNet-like, activations channels-last):
//! - input: the frame at 1/4 ([`net_input`]: 4x4 means; 7 planes: RGB normalised by the frame's
//!   mean and std + 1, RGB / 255, the pixel row 0..1);
//! - stem: 3x3 convolution of stride 2 to 16 channels, batch norm, ReLU (1/8);
//! - four separable stages: depthwise 3x3 (the first of stride 2, to 1/16; then dilated 2, 4,
//!   8), pointwise 1x1 to 32 channels, batch norm, ReLU;
//! - head: 1x1 to one grass logit per 16x16 pixels; a block's score is that map sampled
//!   bilinearly at the block's centre ([`sample_at`]).
//!
//! It is shaped as two paths so the trainer can be checked: [`Trainer`] runs batches in
//! training mode (batch statistics) with the backward pass written out by hand, checked against
//! finite differences in the tests; [`Net::forward`] is the inference pass, batch norm applied
//! from running statistics, a plain scalar loop per layer (the reference a fast kernel must
//! equal). Parameters live in one flat vector ([`Layout`]) so AdamW and the model file treat
//! them alike.
//!
//! How it is used: `grassd train` (with the default trees, or `--network` with another
//! learned classifier) trains a network term per fold and one on every frame alongside the
//! trees ([`super::classifier::learn_kfold`]), and stores the last as the model file's
//! `classifier.network` ([`NetworkTerm`]: the networks and their blend weight; the loader
//! calls [`Net::validate`]). A term holds two networks by default, trained alike from
//! consecutive seeds, whose logit maps are averaged: two seeds' networks differ enough on
//! held-out frames (obstacle recall 0.770 and 0.791 at 0.95 grass recall) that their mean
//! is the safer bet than either, at ~0.16 ms more per frame. The pipeline runs it through [`super::net_infer`] (batch
//! norm folded, AVX2 + FMA or AVX-512 kernels, checked against [`Net::forward`]). The accuracy study
//! measures it with the default protocol (`examples/accuracy_study.rs --only network`).
//! Training cost, measured: ~50 ms per frame and step on one core (about 7 min per network for
//! 100 epochs over 83 ycor-dev frames).

/// Planes of the network input.
pub const INPUT_PLANES: usize = 7;
/// The input is the frame shrunk by this factor.
pub const IN_SCALE: usize = 4;
/// The output has one logit per this many pixels, each way.
pub const OUT_SCALE: usize = 16;
/// Channels after the stem.
pub const STEM: usize = 16;
/// Channels of the separable stages.
pub const WIDTH: usize = 32;
/// Depthwise stages: (stride, dilation).
pub const STAGES: [(usize, usize); 4] = [(2, 1), (1, 2), (1, 4), (1, 8)];
const BN_EPS: f32 = 1e-5;
/// The largest magnitude a stored parameter or batch-norm statistic may have.
const MAX_VALUE: f32 = 1e4;
const BN_MOMENTUM: f32 = 0.1;
const TAPS: usize = 9;

/// An activation map, channels-last: `data[(y * w + x) * c + channel]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Map {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

impl Map {
    pub fn zeros(h: usize, w: usize, c: usize) -> Map {
        Map {
            h,
            w,
            c,
            data: vec![0.0; h * w * c],
        }
    }

    fn pixels(&self) -> usize {
        self.h * self.w
    }
}

/// Where each parameter tensor sits in the flat parameter vector.
#[derive(Clone, Copy, Debug)]
pub struct Layout;

/// One stage's parameter ranges.
#[derive(Clone, Copy, Debug)]
struct StageAt {
    dw: usize,
    pw: usize,
    gamma: usize,
    beta: usize,
    cin: usize,
}

impl Layout {
    const STEM_W: usize = 0;
    const STEM_GAMMA: usize = TAPS * INPUT_PLANES * STEM;
    const STEM_BETA: usize = Self::STEM_GAMMA + STEM;
    const FIRST_STAGE: usize = Self::STEM_BETA + STEM;

    fn stage(i: usize) -> StageAt {
        let mut at = Self::FIRST_STAGE;
        for j in 0..i {
            at += Self::stage_len(Self::stage_cin(j));
        }
        let cin = Self::stage_cin(i);
        StageAt {
            dw: at,
            pw: at + TAPS * cin,
            gamma: at + TAPS * cin + cin * WIDTH,
            beta: at + TAPS * cin + cin * WIDTH + WIDTH,
            cin,
        }
    }

    fn stage_cin(i: usize) -> usize {
        if i == 0 {
            STEM
        } else {
            WIDTH
        }
    }

    fn stage_len(cin: usize) -> usize {
        TAPS * cin + cin * WIDTH + 2 * WIDTH
    }

    fn head() -> usize {
        let last = Self::stage(STAGES.len() - 1);
        last.beta + WIDTH
    }

    /// Number of learned parameters (5 921).
    pub const fn len() -> usize {
        // stem + 4 stages + head weights and bias, spelled out so it is a constant.
        TAPS * INPUT_PLANES * STEM
            + 2 * STEM
            + (TAPS * STEM + STEM * WIDTH + 2 * WIDTH)
            + 3 * (TAPS * WIDTH + WIDTH * WIDTH + 2 * WIDTH)
            + WIDTH
            + 1
    }

    /// Channels of each batch norm, in order (stem, then the stages).
    fn bn_offsets(i: usize) -> (usize, usize) {
        if i == 0 {
            (0, STEM)
        } else {
            (STEM + (i - 1) * WIDTH, WIDTH)
        }
    }

    /// Length of the running-statistics vectors (every batch norm's channels).
    pub const fn bn_len() -> usize {
        STEM + STAGES.len() * WIDTH
    }
}

/// The learned network: parameters (see [`Layout`]) and batch norm's running statistics.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Net {
    pub params: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
}

/// Deterministic generator for initialisation and augmentation (SplitMix64).
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [-bound, bound).
    fn symmetric(&mut self, bound: f64) -> f32 {
        ((self.unit() * 2.0 - 1.0) * bound) as f32
    }

    /// Uniform in 0..n.
    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize % n.max(1)
    }
}

impl Net {
    /// PyTorch's default initialisation: weights and biases uniform in ±1/√fan-in, batch norm
    /// scale 1 and shift 0, running statistics 0 and 1.
    pub fn init(seed: u64) -> Net {
        let mut rng = Rng::new(seed);
        let mut p = vec![0f32; Layout::len()];
        let fill = |p: &mut [f32], rng: &mut Rng, fan_in: usize| {
            let bound = 1.0 / (fan_in as f64).sqrt();
            p.iter_mut().for_each(|v| *v = rng.symmetric(bound));
        };
        let stem_w = Layout::STEM_W..Layout::STEM_GAMMA;
        fill(&mut p[stem_w], &mut rng, TAPS * INPUT_PLANES);
        p[Layout::STEM_GAMMA..Layout::STEM_BETA].fill(1.0);
        for i in 0..STAGES.len() {
            let s = Layout::stage(i);
            fill(&mut p[s.dw..s.pw], &mut rng, TAPS);
            fill(&mut p[s.pw..s.gamma], &mut rng, s.cin);
            p[s.gamma..s.beta].fill(1.0);
        }
        let h = Layout::head();
        fill(&mut p[h..h + WIDTH + 1], &mut rng, WIDTH);
        Net {
            params: p,
            running_mean: vec![0.0; Layout::bn_len()],
            running_var: vec![1.0; Layout::bn_len()],
        }
    }

    /// Checks the vectors' lengths and that every value is finite (a model file's network).
    pub fn validate(&self) -> Result<(), String> {
        for (name, v, n) in [
            ("params", &self.params, Layout::len()),
            ("running_mean", &self.running_mean, Layout::bn_len()),
            ("running_var", &self.running_var, Layout::bn_len()),
        ] {
            if v.len() != n {
                return Err(format!("{name} has {} values, expected {n}", v.len()));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}[{i}] is not a finite number"));
            }
            // A trained network's values are of order 1; huge ones overflow f32 through the
            // layers and would score every block +inf.
            if let Some(i) = v.iter().position(|x| x.abs() > MAX_VALUE) {
                return Err(format!(
                    "{name}[{i}] = {} is beyond ±{MAX_VALUE:e} (not a trained network)",
                    v[i]
                ));
            }
        }
        if let Some(i) = self.running_var.iter().position(|&v| v < 0.0) {
            return Err(format!("running_var[{i}] is negative"));
        }
        Ok(())
    }

    /// Inference: the logit map of one input (from [`net_input`]), batch norm from the running
    /// statistics.
    pub fn forward(&self, input: &Map) -> Map {
        let p = &self.params;
        let mut z = conv_stem(input, &p[Layout::STEM_W..Layout::STEM_GAMMA]);
        self.bn_eval(0, &mut z);
        relu(&mut z);
        for (i, &(stride, dilation)) in STAGES.iter().enumerate() {
            let s = Layout::stage(i);
            let a = depthwise(&z, &p[s.dw..s.pw], stride, dilation);
            z = pointwise(&a, &p[s.pw..s.gamma], WIDTH);
            self.bn_eval(i + 1, &mut z);
            relu(&mut z);
        }
        head(&z, &p[Layout::head()..])
    }

    fn bn_eval(&self, layer: usize, z: &mut Map) {
        let (at, c) = Layout::bn_offsets(layer);
        let (g, b) = self.gamma_beta(layer);
        let mut scale = vec![0f32; c];
        let mut shift = vec![0f32; c];
        for k in 0..c {
            scale[k] = g[k] / (self.running_var[at + k] + BN_EPS).sqrt();
            shift[k] = b[k] - self.running_mean[at + k] * scale[k];
        }
        for px in z.data.chunks_exact_mut(c) {
            for k in 0..c {
                px[k] = px[k] * scale[k] + shift[k];
            }
        }
    }

    /// The weights with each batch norm folded into the layer before it (inference only):
    /// every layer becomes a convolution, a bias and a ReLU, as [`super::net_infer`] runs it.
    pub(super) fn folded(&self) -> Folded {
        let p = &self.params;
        let bn = |layer: usize| -> (Vec<f32>, Vec<f32>) {
            let (at, c) = Layout::bn_offsets(layer);
            let (g, b) = self.gamma_beta(layer);
            let scale: Vec<f32> = (0..c)
                .map(|k| g[k] / (self.running_var[at + k] + BN_EPS).sqrt())
                .collect();
            let shift = (0..c)
                .map(|k| b[k] - self.running_mean[at + k] * scale[k])
                .collect();
            (scale, shift)
        };
        // Weights laid out [..][out]: scale each output channel.
        let scaled = |w: &[f32], scale: &[f32]| -> Vec<f32> {
            w.iter()
                .enumerate()
                .map(|(i, v)| v * scale[i % scale.len()])
                .collect()
        };
        let (stem_scale, stem_b) = bn(0);
        let stage = |i: usize| {
            let s = Layout::stage(i);
            let (scale, shift) = bn(i + 1);
            FoldedStage {
                dw: p[s.dw..s.pw].to_vec(),
                pw: scaled(&p[s.pw..s.gamma], &scale),
                bias: shift,
            }
        };
        Folded {
            stem_w: scaled(&p[Layout::STEM_W..Layout::STEM_GAMMA], &stem_scale),
            stem_b,
            stages: [stage(0), stage(1), stage(2), stage(3)],
            head: p[Layout::head()..Layout::head() + WIDTH + 1].to_vec(),
        }
    }

    fn gamma_beta(&self, layer: usize) -> (&[f32], &[f32]) {
        let p = &self.params;
        if layer == 0 {
            (
                &p[Layout::STEM_GAMMA..Layout::STEM_BETA],
                &p[Layout::STEM_BETA..Layout::FIRST_STAGE],
            )
        } else {
            let s = Layout::stage(layer - 1);
            (&p[s.gamma..s.beta], &p[s.beta..s.beta + WIDTH])
        }
    }
}

/// [`Net`]'s weights for inference, batch norm folded in (see [`Net::folded`]).
#[derive(Clone, Debug)]
pub(super) struct Folded {
    /// `[tap][in][STEM]`.
    pub stem_w: Vec<f32>,
    pub stem_b: Vec<f32>,
    pub stages: [FoldedStage; 4],
    /// `WIDTH` weights, then the bias.
    pub head: Vec<f32>,
}

/// One separable stage, folded: depthwise `[tap][in]`, pointwise `[in][WIDTH]`, its bias.
#[derive(Clone, Debug)]
pub(super) struct FoldedStage {
    pub dw: Vec<f32>,
    pub pw: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The network as one term of a learned block classifier's score (`classifier.network` in the
/// model file): a block's score before the neighbour spread is
/// `(1 − blend) × classifier score + blend × the network's logit at the block's centre`.
/// With several networks (trained alike from different seeds: an ensemble), the logit is
/// the mean of theirs; in the file, one network is `net` (as files before ensembles) and
/// several are `nets`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "NetworkTermFile", into = "NetworkTermFile")]
pub struct NetworkTerm {
    pub blend: f32,
    /// At least one.
    pub nets: Vec<Net>,
}

/// The most networks a [`NetworkTerm`] averages (`grassd train --net-members`).
pub const MAX_MEMBERS: usize = 4;

/// [`NetworkTerm`] as the model file spells it.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NetworkTermFile {
    blend: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    net: Option<Net>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    nets: Vec<Net>,
}

impl TryFrom<NetworkTermFile> for NetworkTerm {
    type Error = String;

    fn try_from(f: NetworkTermFile) -> Result<Self, String> {
        let nets = match (f.net, f.nets.is_empty()) {
            (Some(net), true) => vec![net],
            (None, false) => f.nets,
            (Some(_), false) => {
                return Err("classifier.network has both `net` and `nets` (give one)".into())
            }
            (None, true) => {
                return Err(
                    "classifier.network has no network (`net`, or a non-empty `nets`)".into(),
                )
            }
        };
        if nets.len() > MAX_MEMBERS {
            return Err(format!(
                "classifier.network.nets holds {} networks, more than {MAX_MEMBERS} (each costs its own pass over every frame)",
                nets.len()
            ));
        }
        Ok(NetworkTerm {
            blend: f.blend,
            nets,
        })
    }
}

impl From<NetworkTerm> for NetworkTermFile {
    fn from(t: NetworkTerm) -> Self {
        let mut nets = t.nets;
        let net = (nets.len() == 1).then(|| nets.remove(0));
        NetworkTermFile {
            blend: t.blend,
            net,
            nets,
        }
    }
}

impl NetworkTerm {
    /// One network and its blend weight.
    pub fn single(blend: f32, net: Net) -> NetworkTerm {
        NetworkTerm {
            blend,
            nets: vec![net],
        }
    }

    /// Checks the blend weight and the networks; the reason names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.blend > 0.0 && self.blend <= 1.0) {
            return Err(format!(
                "classifier.network.blend = {} (must be above 0 and at most 1)",
                self.blend
            ));
        }
        match self.nets.as_slice() {
            [] => Err("classifier.network has no network".into()),
            [one] => one
                .validate()
                .map_err(|r| format!("classifier.network.net.{r}")),
            many => many.iter().enumerate().try_for_each(|(i, n)| {
                n.validate()
                    .map_err(|r| format!("classifier.network.nets[{i}].{r}"))
            }),
        }
    }

    /// The reference logit map of one input: the mean of the networks' [`Net::forward`].
    pub fn forward(&self, input: &Map) -> Map {
        let mut maps = self.nets.iter().map(|n| n.forward(input));
        let mut sum = maps.next().expect("a network term has a network");
        for m in maps {
            sum.data.iter_mut().zip(&m.data).for_each(|(s, v)| *s += v);
        }
        let inv = 1.0 / self.nets.len() as f32;
        sum.data.iter_mut().for_each(|s| *s *= inv);
        sum
    }

    /// `scores[i] = (1 − blend) · scores[i] + blend · logits[i]`; a logit that is not a finite
    /// number (an overflow) counts as certainly not grass, never as certainly grass.
    pub fn blend_into(&self, logits: &[f32], scores: &mut [f32]) {
        for (s, &z) in scores.iter_mut().zip(logits) {
            let z = if z.is_finite() { z } else { f32::NEG_INFINITY };
            *s = (1.0 - self.blend) * *s + self.blend * z;
        }
    }
}

/// The logit map sampled at the centre of every cell of a `cols` x `rows` grid of
/// `block`-pixel cells `stride` apart (row-major into `out`), as [`sample_at`].
pub fn cell_logits(
    logit: &Map,
    input: &Map,
    (cols, rows): (usize, usize),
    (block, stride): (usize, usize),
    out: &mut [f32],
) {
    let c = block / 2;
    for (i, o) in out.iter_mut().enumerate().take(cols * rows) {
        let (r, col) = (i / cols, i % cols);
        *o = sample_at(logit, input, col * stride + c, r * stride + c);
    }
}

with_avx2! {
    fn conv_stem(x: &Map, w: &[f32]) -> Map = conv_stem_plain;
    fn depthwise(x: &Map, w: &[f32], stride: usize, dilation: usize) -> Map = depthwise_plain;
    fn pointwise(x: &Map, w: &[f32], cout: usize) -> Map = pointwise_plain;
    fn pointwise_backward(x: &Map, dy: &Map, w: &[f32], dw: &mut [f32]) -> Map = pointwise_backward_plain;
    fn depthwise_backward(x: &Map, dy: &Map, w: &[f32], dw: &mut [f32], stride: usize, dilation: usize) -> Map = depthwise_backward_plain;
    fn conv_stem_backward(x: &Map, dy: &Map, dw: &mut [f32]) = conv_stem_backward_plain;
}

/// Output size of a 3x3 convolution with padding = dilation.
fn out_len(n: usize, stride: usize) -> usize {
    n.div_ceil(stride)
}

/// Full 3x3 convolution, stride 2, padding 1; weights `[tap][in][out]`, no bias.
#[inline(always)]
fn conv_stem_plain(x: &Map, w: &[f32]) -> Map {
    let (cin, cout) = (x.c, STEM);
    debug_assert_eq!(w.len(), TAPS * cin * cout);
    let mut out = Map::zeros(out_len(x.h, 2), out_len(x.w, 2), cout);
    for oy in 0..out.h {
        for ox in 0..out.w {
            let o = &mut out.data[(oy * out.w + ox) * cout..][..cout];
            for t in 0..TAPS {
                let Some((iy, ix)) = tap_source(oy, ox, t, 2, 1, x.h, x.w) else {
                    continue;
                };
                let px = &x.data[(iy * x.w + ix) * cin..][..cin];
                for (ci, &v) in px.iter().enumerate() {
                    let wr = &w[(t * cin + ci) * cout..][..cout];
                    for k in 0..cout {
                        o[k] += v * wr[k];
                    }
                }
            }
        }
    }
    out
}

/// The input pixel read by tap `t` of output `(oy, ox)`, or `None` in the zero padding.
#[inline]
fn tap_source(
    oy: usize,
    ox: usize,
    t: usize,
    stride: usize,
    dilation: usize,
    h: usize,
    w: usize,
) -> Option<(usize, usize)> {
    let iy = (oy * stride + (t / 3) * dilation).checked_sub(dilation)?;
    let ix = (ox * stride + (t % 3) * dilation).checked_sub(dilation)?;
    (iy < h && ix < w).then_some((iy, ix))
}

/// Depthwise 3x3, padding = dilation; weights `[tap][channel]`, no bias.
#[inline(always)]
fn depthwise_plain(x: &Map, w: &[f32], stride: usize, dilation: usize) -> Map {
    let c = x.c;
    let mut out = Map::zeros(out_len(x.h, stride), out_len(x.w, stride), c);
    for oy in 0..out.h {
        for ox in 0..out.w {
            let o = &mut out.data[(oy * out.w + ox) * c..][..c];
            for t in 0..TAPS {
                let Some((iy, ix)) = tap_source(oy, ox, t, stride, dilation, x.h, x.w) else {
                    continue;
                };
                let px = &x.data[(iy * x.w + ix) * c..][..c];
                let wt = &w[t * c..][..c];
                for k in 0..c {
                    o[k] += px[k] * wt[k];
                }
            }
        }
    }
    out
}

/// 1x1 convolution; weights `[in][out]`, no bias.
#[inline(always)]
fn pointwise_plain(x: &Map, w: &[f32], cout: usize) -> Map {
    let cin = x.c;
    let mut out = Map::zeros(x.h, x.w, cout);
    for (px, o) in x
        .data
        .chunks_exact(cin)
        .zip(out.data.chunks_exact_mut(cout))
    {
        for (ci, &v) in px.iter().enumerate() {
            let wr = &w[ci * cout..][..cout];
            for k in 0..cout {
                o[k] += v * wr[k];
            }
        }
    }
    out
}

fn relu(z: &mut Map) {
    z.data.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// 1x1 to one channel plus bias: `w` holds `WIDTH` weights then the bias.
fn head(x: &Map, w: &[f32]) -> Map {
    let mut out = Map::zeros(x.h, x.w, 1);
    for (px, o) in x.data.chunks_exact(x.c).zip(out.data.iter_mut()) {
        let mut s = w[x.c];
        for k in 0..x.c {
            s += px[k] * w[k];
        }
        *o = s;
    }
    out
}

/// The network input for an RGB frame (`rgb` row-major, 3 bytes per pixel): the frame at
/// 1/4 (means of 4x4 pixels; a partial last row or column of tiles is dropped), 7 planes.
/// `None` when the frame is smaller than one input tile or `rgb` is too short.
pub fn net_input(rgb: &[u8], width: usize, height: usize) -> Option<Map> {
    let mut out = Map::default();
    net_input_into(rgb, width, height, &mut out).then_some(out)
}

/// [`net_input`] into `out`, reusing its buffer (the tile means are a temporary; the
/// pipeline keeps a [`TileMeans`] and never builds this input, see
/// [`super::net_infer::NetRunner::cell_logits`]); false (and `out` untouched) when the frame
/// is too small or `rgb` too short.
pub fn net_input_into(rgb: &[u8], width: usize, height: usize, out: &mut Map) -> bool {
    let mut tiles = TileMeans::default();
    if !tiles.compute(rgb, width, height) {
        return false;
    }
    tiles.expand_into(out);
    true
}

/// A frame at 1/4 as the network's input is made from it: each 4x4 tile's mean R, G and B
/// (3 planes, exact multiples of 1/16) and the frame's moments of those means. The input's
/// 7 planes are affine in these (normalised colour, raw colour / 255, the row), which lets
/// the pipeline fold the input into the stem's weights per frame
/// ([`super::net_infer`]) instead of building a 7-plane map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TileMeans {
    /// `h x w x 3` tile means.
    pub map: Map,
    /// Per channel: the mean of the tile means, and 1 / (their standard deviation + 1).
    pub mean: [f64; 3],
    pub inv: [f64; 3],
}

impl TileMeans {
    /// The tile means and moments of one RGB frame (`rgb` row-major, 3 bytes per pixel; a
    /// partial last row or column of tiles is dropped), reusing the buffer; false (and
    /// `self` untouched) when the frame is smaller than one tile or `rgb` is too short.
    pub fn compute(&mut self, rgb: &[u8], width: usize, height: usize) -> bool {
        tile_means_built(self, rgb, width, height)
    }

    /// The network input ([`net_input`], 7 planes) these means make, into `out`.
    pub fn expand_into(&self, out: &mut Map) {
        let (w4, h4) = (self.map.w, self.map.h);
        (out.h, out.w, out.c) = (h4, w4, INPUT_PLANES);
        out.data.resize(h4 * w4 * INPUT_PLANES, 0.0);
        let scaled = scaled_tile_means();
        let area = (IN_SCALE * IN_SCALE) as f32;
        for (i, (o, v)) in out
            .data
            .chunks_exact_mut(INPUT_PLANES)
            .zip(self.map.data.chunks_exact(3))
            .enumerate()
        {
            for c in 0..3 {
                o[c] = ((v[c] as f64 - self.mean[c]) * self.inv[c]) as f32;
                // v * 16 is the tile's integer sum, exactly.
                o[3 + c] = scaled[(v[c] * area) as usize];
            }
            o[6] = row_plane(i / w4, h4);
        }
    }
}

/// The input's row plane at tile row `y` of `h4`: 0 at the top, 1 at the bottom.
pub(super) fn row_plane(y: usize, h4: usize) -> f32 {
    if h4 > 1 {
        y as f32 / (h4 - 1) as f32
    } else {
        0.0
    }
}

with_avx2! {
    fn tile_means_built(t: &mut TileMeans, rgb: &[u8], width: usize, height: usize) -> bool = tile_means_plain;
}

#[inline(always)]
fn tile_means_plain(t: &mut TileMeans, rgb: &[u8], width: usize, height: usize) -> bool {
    let (w4, h4) = (width / IN_SCALE, height / IN_SCALE);
    if w4 == 0 || h4 == 0 || rgb.len() < width * height * 3 {
        return false;
    }
    let out = &mut t.map;
    (out.h, out.w, out.c) = (h4, w4, 3);
    out.data.resize(h4 * w4 * 3, 0.0);
    // The frame's moments in integers: a tile's mean is its sum / 16, so the sums of means and
    // of squared means are these integers / 16 and / 256, exactly (as an f64 sum of the means
    // would be: every term is a multiple of 1/256 far below 2^53), without a chain of dependent
    // floating-point adds per tile.
    let mut sum = [0u64; 3];
    let mut sq = [0u64; 3];
    let area = (IN_SCALE * IN_SCALE) as f32;
    for y in 0..h4 {
        // Column sums of the tile row's 4 pixel rows, a chunk of tiles at a time, then the
        // sums of 4 neighbouring pixels' same channel at every offset (`cols[j] + cols[j + 3]
        // + cols[j + 6] + cols[j + 9]`, of which a tile's are at 12 t + c): both loops of
        // plain lanes the compiler vectorises, where summing each tile's 4 pixels in turn
        // did not vectorise.
        const CHUNK: usize = 64;
        const TILE: usize = IN_SCALE * 3;
        let mut cols = [0u16; CHUNK * TILE + TILE];
        let mut tiles4 = [0u16; CHUNK * TILE];
        let mut x0 = 0;
        while x0 < w4 {
            let tiles = CHUNK.min(w4 - x0);
            let n = tiles * TILE;
            let first = (IN_SCALE * y * width + IN_SCALE * x0) * 3;
            cols[..n].fill(0);
            for dy in 0..IN_SCALE {
                let row = &rgb[first + dy * width * 3..][..n];
                for (s, &b) in cols[..n].iter_mut().zip(row) {
                    *s += b as u16;
                }
            }
            for (j, s) in tiles4[..n].iter_mut().enumerate() {
                *s = cols[j] + cols[j + 3] + cols[j + 6] + cols[j + 9];
            }
            let o = &mut out.data[(y * w4 + x0) * 3..][..tiles * 3];
            for (o, tile) in o.chunks_exact_mut(3).zip(tiles4[..n].chunks_exact(TILE)) {
                for c in 0..3 {
                    let acc = tile[c] as u64;
                    o[c] = acc as f32 / area;
                    sum[c] += acc;
                    sq[c] += acc * acc;
                }
            }
            x0 += tiles;
        }
    }
    let n = (w4 * h4) as f64;
    let area = area as f64;
    t.mean = sum.map(|s| s as f64 / area / n);
    t.inv = [0, 1, 2].map(|c| {
        let var = sq[c] as f64 / (area * area) / n - t.mean[c] * t.mean[c];
        1.0 / (var.max(0.0).sqrt() + 1.0)
    });
    true
}

/// `(sum / 16) / 255` for every possible 4x4 tile sum, as `f32`: the raw colour planes of
/// [`net_input`] by lookup instead of a division per value (the same bits).
fn scaled_tile_means() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let area = (IN_SCALE * IN_SCALE) as f32;
        (0..=255 * IN_SCALE * IN_SCALE)
            .map(|s| ((s as f32 / area) as f64 / 255.0) as f32)
            .collect()
    })
}

/// The logit map sampled bilinearly at full-resolution pixel `(x, y)` of a `width` x `height`
/// frame whose input was [`net_input`] (PyTorch's `interpolate(..., align_corners=False)`).
pub fn sample_at(logit: &Map, input: &Map, x: usize, y: usize) -> f32 {
    let coord = |p: usize, full: usize, n: usize| -> (usize, usize, f32) {
        let s = ((p as f64 + 0.5) * n as f64 / full as f64 - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, (s - i0 as f64).clamp(0.0, 1.0) as f32)
    };
    let (x0, x1, fx) = coord(x, input.w * IN_SCALE, logit.w);
    let (y0, y1, fy) = coord(y, input.h * IN_SCALE, logit.h);
    let at = |yy: usize, xx: usize| logit.data[yy * logit.w + xx];
    let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
    let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Dense training target of one frame: per 16x16 cell (whole cells only), the grass share
/// among labelled pixels and the labelled share (the cell's weight). `mask` holds 255 for
/// grass, 0 for not grass, anything in 64..192 for "ignore" (as `frame::load_mask` gives).
#[derive(Clone, Debug, PartialEq)]
pub struct Target {
    pub h: usize,
    pub w: usize,
    pub grass: Vec<f32>,
    pub weight: Vec<f32>,
}

impl Target {
    pub fn from_mask(mask: &[u8], width: usize, height: usize) -> Target {
        let (w, h) = (width / OUT_SCALE, height / OUT_SCALE);
        let mut grass = vec![0f32; w * h];
        let mut weight = vec![0f32; w * h];
        let area = (OUT_SCALE * OUT_SCALE) as f32;
        for cy in 0..h {
            for cx in 0..w {
                let (mut g, mut known) = (0u32, 0u32);
                for y in cy * OUT_SCALE..(cy + 1) * OUT_SCALE {
                    for &m in &mask[y * width + cx * OUT_SCALE..][..OUT_SCALE] {
                        match m {
                            192..=255 => {
                                g += 1;
                                known += 1
                            }
                            0..=63 => known += 1,
                            _ => {}
                        }
                    }
                }
                let i = cy * w + cx;
                weight[i] = known as f32 / area;
                grass[i] = if known > 0 {
                    g as f32 / known as f32
                } else {
                    0.0
                };
            }
        }
        Target {
            h,
            w,
            grass,
            weight,
        }
    }

    fn mirrored(&self) -> Target {
        let flip = |v: &[f32]| -> Vec<f32> {
            v.chunks_exact(self.w.max(1))
                .flat_map(|row| row.iter().rev().copied())
                .collect()
        };
        Target {
            h: self.h,
            w: self.w,
            grass: flip(&self.grass),
            weight: flip(&self.weight),
        }
    }
}

fn mirrored(m: &Map) -> Map {
    let mut out = m.clone();
    for y in 0..m.h {
        for x in 0..m.w {
            let src = &m.data[(y * m.w + x) * m.c..][..m.c];
            out.data[(y * m.w + (m.w - 1 - x)) * m.c..][..m.c].copy_from_slice(src);
        }
    }
    out
}

/// Weighted binary cross-entropy of a batch of logit maps against their targets (cells of the
/// map outside the target get no loss), and its gradient per logit. Mean over the weight.
fn loss_and_grad(logits: &[Map], targets: &[&Target]) -> (f64, Vec<Map>) {
    let total: f64 = targets
        .iter()
        .map(|t| t.weight.iter().map(|&w| w as f64).sum::<f64>())
        .sum();
    let norm = if total > 0.0 { 1.0 / total } else { 0.0 };
    let mut loss = 0.0;
    let mut grads = Vec::with_capacity(logits.len());
    for (z, t) in logits.iter().zip(targets) {
        let mut g = Map::zeros(z.h, z.w, 1);
        for y in 0..t.h.min(z.h) {
            for x in 0..t.w.min(z.w) {
                let (zi, ti) = (z.data[y * z.w + x] as f64, y * t.w + x);
                let (p, wt) = (t.grass[ti] as f64, t.weight[ti] as f64);
                // log(1 + e^z) - p z, stable for either sign of z.
                let softplus = zi.max(0.0) + (-zi.abs()).exp().ln_1p();
                loss += wt * (softplus - p * zi) * norm;
                let sig = 1.0 / (1.0 + (-zi).exp());
                g.data[y * z.w + x] = (wt * (sig - p) * norm) as f32;
            }
        }
        grads.push(g);
    }
    (loss, grads)
}

/// What the forward pass of one batch keeps for the backward pass.
struct Cache {
    input: Vec<Map>,
    /// Per batch norm layer: normalised values (x̂) and 1/σ per channel.
    xhat: Vec<Vec<Map>>,
    inv_std: Vec<Vec<f32>>,
    /// Per batch norm layer: the batch's mean and (biased) variance.
    batch_mean: Vec<Vec<f32>>,
    batch_var: Vec<Vec<f32>>,
    /// Post-ReLU output of each layer (stem, stages).
    act: Vec<Vec<Map>>,
    /// Depthwise output of each stage (the pointwise's input).
    dw_out: Vec<Vec<Map>>,
}

/// Batch norm in training mode over every pixel of every map of the batch; returns x̂, 1/σ,
/// the batch mean and variance, leaves γx̂ + β in `z`, and updates the running statistics.
fn bn_train(
    z: &mut [Map],
    gamma: &[f32],
    beta: &[f32],
    running_mean: &mut [f32],
    running_var: &mut [f32],
) -> (Vec<Map>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let mut sum = vec![0f64; c];
    let mut sq = vec![0f64; c];
    let mut n = 0usize;
    for m in z.iter() {
        n += m.pixels();
        for px in m.data.chunks_exact(c) {
            for k in 0..c {
                sum[k] += px[k] as f64;
                sq[k] += px[k] as f64 * px[k] as f64;
            }
        }
    }
    let nf = n.max(1) as f64;
    let mut mean = vec![0f32; c];
    let mut inv_std = vec![0f32; c];
    let mut variance = vec![0f32; c];
    for k in 0..c {
        let mu = sum[k] / nf;
        let var = (sq[k] / nf - mu * mu).max(0.0);
        mean[k] = mu as f32;
        variance[k] = var as f32;
        inv_std[k] = (1.0 / (var + BN_EPS as f64).sqrt()) as f32;
        let unbiased = if n > 1 { var * nf / (nf - 1.0) } else { var };
        running_mean[k] = (1.0 - BN_MOMENTUM) * running_mean[k] + BN_MOMENTUM * mu as f32;
        running_var[k] = (1.0 - BN_MOMENTUM) * running_var[k] + BN_MOMENTUM * unbiased as f32;
    }
    let mut xhat = Vec::with_capacity(z.len());
    for m in z.iter_mut() {
        let mut xh = m.clone();
        for (px, h) in m.data.chunks_exact_mut(c).zip(xh.data.chunks_exact_mut(c)) {
            for k in 0..c {
                h[k] = (px[k] - mean[k]) * inv_std[k];
                px[k] = gamma[k] * h[k] + beta[k];
            }
        }
        xhat.push(xh);
    }
    (xhat, inv_std, mean, variance)
}

/// Backward of batch norm (training mode): `dy` holds dL/d(output) and becomes dL/d(input);
/// adds dL/dγ and dL/dβ.
fn bn_backward(
    dy: &mut [Map],
    xhat: &[Map],
    inv_std: &[f32],
    gamma: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    let c = gamma.len();
    let mut sum_dy = vec![0f64; c];
    let mut sum_dy_xhat = vec![0f64; c];
    let mut n = 0usize;
    for (d, xh) in dy.iter().zip(xhat) {
        n += d.pixels();
        for (dp, hp) in d.data.chunks_exact(c).zip(xh.data.chunks_exact(c)) {
            for k in 0..c {
                sum_dy[k] += dp[k] as f64;
                sum_dy_xhat[k] += dp[k] as f64 * hp[k] as f64;
            }
        }
    }
    let nf = n.max(1) as f64;
    for k in 0..c {
        dbeta[k] += sum_dy[k] as f32;
        dgamma[k] += sum_dy_xhat[k] as f32;
    }
    let mean_dy: Vec<f32> = sum_dy.iter().map(|s| (s / nf) as f32).collect();
    let mean_dy_xhat: Vec<f32> = sum_dy_xhat.iter().map(|s| (s / nf) as f32).collect();
    for (d, xh) in dy.iter_mut().zip(xhat) {
        for (dp, hp) in d.data.chunks_exact_mut(c).zip(xh.data.chunks_exact(c)) {
            for k in 0..c {
                dp[k] = gamma[k] * inv_std[k] * (dp[k] - mean_dy[k] - hp[k] * mean_dy_xhat[k]);
            }
        }
    }
}

/// dL/d(pre-activation) from dL/d(post-activation), in place.
fn relu_backward(d: &mut Map, act: &Map) {
    for (g, &a) in d.data.iter_mut().zip(&act.data) {
        if a <= 0.0 {
            *g = 0.0;
        }
    }
}

/// Backward of [`pointwise`]: adds dL/dW, returns dL/dx. The weights are transposed first so
/// both products run over contiguous channels (dL/dx still sums the outputs in order).
#[inline(always)]
fn pointwise_backward_plain(x: &Map, dy: &Map, w: &[f32], dw: &mut [f32]) -> Map {
    let (cin, cout) = (x.c, dy.c);
    let mut wt = vec![0f32; cin * cout];
    for ci in 0..cin {
        for k in 0..cout {
            wt[k * cin + ci] = w[ci * cout + k];
        }
    }
    let mut dx = Map::zeros(x.h, x.w, cin);
    for ((px, dp), dxp) in x
        .data
        .chunks_exact(cin)
        .zip(dy.data.chunks_exact(cout))
        .zip(dx.data.chunks_exact_mut(cin))
    {
        for (ci, &v) in px.iter().enumerate() {
            let dwr = &mut dw[ci * cout..][..cout];
            for k in 0..cout {
                dwr[k] += v * dp[k];
            }
        }
        for (k, &g) in dp.iter().enumerate() {
            let wr = &wt[k * cin..][..cin];
            for ci in 0..cin {
                dxp[ci] += wr[ci] * g;
            }
        }
    }
    dx
}

/// Backward of [`depthwise`]: adds dL/dW, returns dL/dx.
#[inline(always)]
fn depthwise_backward_plain(
    x: &Map,
    dy: &Map,
    w: &[f32],
    dw: &mut [f32],
    stride: usize,
    dilation: usize,
) -> Map {
    let c = x.c;
    let mut dx = Map::zeros(x.h, x.w, c);
    for oy in 0..dy.h {
        for ox in 0..dy.w {
            let g = &dy.data[(oy * dy.w + ox) * c..][..c];
            for t in 0..TAPS {
                let Some((iy, ix)) = tap_source(oy, ox, t, stride, dilation, x.h, x.w) else {
                    continue;
                };
                let at = (iy * x.w + ix) * c;
                let (xs, dxs) = (&x.data[at..][..c], &mut dx.data[at..][..c]);
                let wt = &w[t * c..][..c];
                let dwt = &mut dw[t * c..][..c];
                for k in 0..c {
                    dwt[k] += xs[k] * g[k];
                    dxs[k] += wt[k] * g[k];
                }
            }
        }
    }
    dx
}

/// Backward of [`conv_stem`] for the weights only (the input needs no gradient).
#[inline(always)]
fn conv_stem_backward_plain(x: &Map, dy: &Map, dw: &mut [f32]) {
    let (cin, cout) = (x.c, dy.c);
    for oy in 0..dy.h {
        for ox in 0..dy.w {
            let g = &dy.data[(oy * dy.w + ox) * cout..][..cout];
            for t in 0..TAPS {
                let Some((iy, ix)) = tap_source(oy, ox, t, 2, 1, x.h, x.w) else {
                    continue;
                };
                let px = &x.data[(iy * x.w + ix) * cin..][..cin];
                for (ci, &v) in px.iter().enumerate() {
                    let dwr = &mut dw[(t * cin + ci) * cout..][..cout];
                    for k in 0..cout {
                        dwr[k] += v * g[k];
                    }
                }
            }
        }
    }
}

/// Training settings (defaults: the script's lead, `--separable --width 16 --epochs 100`).
#[derive(Clone, Copy, Debug)]
pub struct TrainParams {
    pub epochs: usize,
    pub batch: usize,
    pub max_lr: f32,
    pub weight_decay: f32,
    pub seed: u64,
}

impl Default for TrainParams {
    fn default() -> Self {
        TrainParams {
            epochs: 100,
            batch: 8,
            max_lr: 3e-3,
            weight_decay: 1e-4,
            seed: 0,
        }
    }
}

/// One training frame: its network input and dense target.
#[derive(Clone, Debug)]
pub struct Example {
    pub input: Map,
    pub target: Target,
}

/// Batch-norm training with a hand-written backward pass, AdamW and a one-cycle schedule
/// (PyTorch's `OneCycleLR` defaults: 30 % warm-up from max/25, cosine, down to max/25e4;
/// β1 cycled 0.95 → 0.85 → 0.95).
pub struct Trainer {
    pub net: Net,
    m: Vec<f32>,
    v: Vec<f32>,
    step: usize,
}

impl Trainer {
    pub fn new(net: Net) -> Trainer {
        let n = net.params.len();
        Trainer {
            net,
            m: vec![0.0; n],
            v: vec![0.0; n],
            step: 0,
        }
    }

    /// Forward in training mode; returns the logits and what backward needs.
    fn forward_train(&mut self, inputs: Vec<Map>) -> (Vec<Map>, Cache) {
        let net = &mut self.net;
        let p = &net.params;
        let mut cache = Cache {
            input: Vec::new(),
            xhat: Vec::new(),
            inv_std: Vec::new(),
            batch_mean: Vec::new(),
            batch_var: Vec::new(),
            act: Vec::new(),
            dw_out: Vec::new(),
        };
        let mut z: Vec<Map> = inputs
            .iter()
            .map(|x| conv_stem(x, &p[Layout::STEM_W..Layout::STEM_GAMMA]))
            .collect();
        for layer in 0..=STAGES.len() {
            if layer > 0 {
                let (stride, dilation) = STAGES[layer - 1];
                let s = Layout::stage(layer - 1);
                let prev = cache.act.last().expect("the stem ran");
                let a: Vec<Map> = prev
                    .iter()
                    .map(|x| depthwise(x, &net.params[s.dw..s.pw], stride, dilation))
                    .collect();
                z = a
                    .iter()
                    .map(|x| pointwise(x, &net.params[s.pw..s.gamma], WIDTH))
                    .collect();
                cache.dw_out.push(a);
            }
            let (g, b) = net.gamma_beta(layer);
            let (g, b) = (g.to_vec(), b.to_vec());
            let (at, c) = Layout::bn_offsets(layer);
            let (xhat, inv_std, mean, var) = bn_train(
                &mut z,
                &g,
                &b,
                &mut net.running_mean[at..at + c],
                &mut net.running_var[at..at + c],
            );
            z.iter_mut().for_each(relu);
            cache.xhat.push(xhat);
            cache.inv_std.push(inv_std);
            cache.batch_mean.push(mean);
            cache.batch_var.push(var);
            cache.act.push(std::mem::take(&mut z));
        }
        let h = Layout::head();
        let logits = cache
            .act
            .last()
            .expect("stages ran")
            .iter()
            .map(|x| head(x, &net.params[h..]))
            .collect();
        cache.input = inputs;
        (logits, cache)
    }

    /// Backward from dL/dlogit: the gradient of every parameter, in [`Layout`] order.
    fn backward(&self, cache: &Cache, dlogit: &[Map]) -> Vec<f32> {
        let p = &self.net.params;
        let mut grad = vec![0f32; p.len()];
        let h = Layout::head();
        let last = cache.act.last().expect("stages ran");
        // Head.
        let mut dy: Vec<Map> = Vec::with_capacity(last.len());
        for (x, g) in last.iter().zip(dlogit) {
            let mut d = Map::zeros(x.h, x.w, x.c);
            for ((px, dp), &gv) in x
                .data
                .chunks_exact(x.c)
                .zip(d.data.chunks_exact_mut(x.c))
                .zip(&g.data)
            {
                for k in 0..x.c {
                    grad[h + k] += px[k] * gv;
                    dp[k] = p[h + k] * gv;
                }
                grad[h + x.c] += gv;
            }
            dy.push(d);
        }
        for layer in (0..=STAGES.len()).rev() {
            for (d, a) in dy.iter_mut().zip(&cache.act[layer]) {
                relu_backward(d, a);
            }
            let (g, _) = self.net.gamma_beta(layer);
            let (ga, be) = if layer == 0 {
                (Layout::STEM_GAMMA, Layout::STEM_BETA)
            } else {
                let s = Layout::stage(layer - 1);
                (s.gamma, s.beta)
            };
            let c = g.len();
            let (dgamma, dbeta) = {
                let (lo, hi) = grad.split_at_mut(be);
                (&mut lo[ga..ga + c], &mut hi[..c])
            };
            bn_backward(
                &mut dy,
                &cache.xhat[layer],
                &cache.inv_std[layer],
                g,
                dgamma,
                dbeta,
            );
            if layer == 0 {
                for (x, d) in cache.input.iter().zip(&dy) {
                    conv_stem_backward(x, d, &mut grad[Layout::STEM_W..Layout::STEM_GAMMA]);
                }
            } else {
                let (stride, dilation) = STAGES[layer - 1];
                let s = Layout::stage(layer - 1);
                let mut next = Vec::with_capacity(dy.len());
                for ((d, a), x) in dy
                    .iter()
                    .zip(&cache.dw_out[layer - 1])
                    .zip(&cache.act[layer - 1])
                {
                    let da = pointwise_backward(a, d, &p[s.pw..s.gamma], &mut grad[s.pw..s.gamma]);
                    next.push(depthwise_backward(
                        x,
                        &da,
                        &p[s.dw..s.pw],
                        &mut grad[s.dw..s.pw],
                        stride,
                        dilation,
                    ));
                }
                dy = next;
            }
        }
        grad
    }

    /// Loss and gradient of one batch (training mode; updates the running statistics).
    pub fn loss_and_gradient(&mut self, inputs: Vec<Map>, targets: &[&Target]) -> (f64, Vec<f32>) {
        let (logits, cache) = self.forward_train(inputs);
        let (loss, dlogit) = loss_and_grad(&logits, targets);
        (loss, self.backward(&cache, &dlogit))
    }

    /// One AdamW step with learning rate `lr` and first-moment decay `beta1`.
    fn adam_step(&mut self, grad: &[f32], lr: f32, beta1: f32, weight_decay: f32) {
        const BETA2: f32 = 0.999;
        const EPS: f32 = 1e-8;
        self.step += 1;
        let bc1 = 1.0 - beta1.powi(self.step as i32);
        let bc2 = 1.0 - BETA2.powi(self.step as i32);
        for (((p, m), v), &g) in self
            .net
            .params
            .iter_mut()
            .zip(&mut self.m)
            .zip(&mut self.v)
            .zip(grad)
        {
            *p -= lr * weight_decay * *p;
            *m = beta1 * *m + (1.0 - beta1) * g;
            *v = BETA2 * *v + (1.0 - BETA2) * g * g;
            *p -= lr * (*m / bc1) / ((*v / bc2).sqrt() + EPS);
        }
    }

    /// Trains on `examples` (mirrored at random, raw colour planes scaled by a random gain in
    /// 0.8..1.2); returns the mean loss of each epoch.
    pub fn train(&mut self, examples: &[&Example], params: &TrainParams) -> Vec<f64> {
        let mut rng = Rng::new(params.seed ^ 0x5eed);
        let batches = examples.len().div_ceil(params.batch.max(1));
        let total = (params.epochs * batches).max(1);
        let mut losses = Vec::with_capacity(params.epochs);
        for _ in 0..params.epochs {
            let mut order: Vec<usize> = (0..examples.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let mut epoch_loss = 0.0;
            for chunk in order.chunks(params.batch.max(1)) {
                let mut inputs = Vec::with_capacity(chunk.len());
                let mut targets = Vec::with_capacity(chunk.len());
                for &i in chunk {
                    let e = &examples[i];
                    let flip = rng.unit() < 0.5;
                    let gain = (0.8 + 0.4 * rng.unit()) as f32;
                    let mut x = if flip {
                        mirrored(&e.input)
                    } else {
                        e.input.clone()
                    };
                    for px in x.data.chunks_exact_mut(INPUT_PLANES) {
                        px[3..6].iter_mut().for_each(|v| *v *= gain);
                    }
                    inputs.push(x);
                    targets.push(if flip {
                        e.target.mirrored()
                    } else {
                        e.target.clone()
                    });
                }
                let refs: Vec<&Target> = targets.iter().collect();
                let (loss, grad) = self.loss_and_gradient(inputs, &refs);
                epoch_loss += loss;
                let (lr, beta1) = one_cycle(self.step, total, params.max_lr);
                self.adam_step(&grad, lr, beta1, params.weight_decay);
            }
            losses.push(epoch_loss / batches as f64);
        }
        losses
    }
}

/// Learning rate and β1 at `step` of `total` (PyTorch `OneCycleLR` defaults).
fn one_cycle(step: usize, total: usize, max_lr: f32) -> (f32, f32) {
    let initial = max_lr / 25.0;
    let min = initial / 1e4;
    let up_end = (0.3 * total as f64) - 1.0;
    let cos = |start: f32, end: f32, pct: f64| -> f32 {
        end + (start - end) / 2.0 * ((std::f64::consts::PI * pct).cos() as f32 + 1.0)
    };
    let s = step as f64;
    if s <= up_end {
        let pct = if up_end > 0.0 { s / up_end } else { 1.0 };
        (cos(initial, max_lr, pct), cos(0.95, 0.85, pct))
    } else {
        let down = (total as f64 - 1.0 - up_end).max(1.0);
        let pct = ((s - up_end) / down).min(1.0);
        (cos(max_lr, min, pct), cos(0.85, 0.95, pct))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_map(h: usize, w: usize, c: usize, rng: &mut Rng) -> Map {
        let mut m = Map::zeros(h, w, c);
        m.data.iter_mut().for_each(|v| *v = rng.symmetric(1.0));
        m
    }

    fn random_target(h: usize, w: usize, rng: &mut Rng) -> Target {
        Target {
            h,
            w,
            grass: (0..h * w).map(|_| rng.unit() as f32).collect(),
            weight: (0..h * w).map(|_| rng.unit() as f32).collect(),
        }
    }

    #[test]
    fn the_layout_covers_every_parameter_once() {
        assert_eq!(
            Layout::len(),
            5921,
            "the script's separable width-16 network"
        );
        assert_eq!(Layout::head() + WIDTH + 1, Layout::len());
        let mut end = Layout::FIRST_STAGE;
        for i in 0..STAGES.len() {
            let s = Layout::stage(i);
            assert_eq!(s.dw, end);
            end = s.beta + WIDTH;
        }
        assert_eq!(end, Layout::head());
    }

    #[test]
    fn convolutions_match_hand_computed_values() {
        // Depthwise 3x3 on a 3x3 single-channel ramp, centre tap only = identity, all taps
        // ones = sum of the in-bounds neighbours.
        let x = Map {
            h: 3,
            w: 3,
            c: 1,
            data: (1..=9).map(|v| v as f32).collect(),
        };
        let ones = vec![1f32; 9];
        let y = depthwise(&x, &ones, 1, 1);
        assert_eq!(y.data, vec![12., 21., 16., 27., 45., 33., 24., 39., 28.]);
        let y = depthwise(&x, &ones, 2, 1);
        assert_eq!((y.h, y.w), (2, 2));
        assert_eq!(y.data, vec![12., 16., 24., 28.]);
        // Dilation 2 on 3x3: only the centre tap is in bounds for the centre pixel.
        let y = depthwise(&x, &ones, 1, 2);
        assert_eq!(y.data[4], 5.0 + 0.0);
        assert_eq!(y.data[0], 1.0 + 3.0 + 7.0 + 9.0);
        // Pointwise: [1, 2] x [[1, 0, 2], [3, 1, 0]] = [7, 2, 2].
        let px = Map {
            h: 1,
            w: 1,
            c: 2,
            data: vec![1.0, 2.0],
        };
        assert_eq!(
            pointwise(&px, &[1., 0., 2., 3., 1., 0.], 3).data,
            vec![7., 2., 2.]
        );
    }

    #[test]
    fn the_input_holds_normalised_and_raw_colour_and_the_row() {
        // 16x8 frame: left half (0, 100, 200), right half (100, 100, 0).
        let (w, h) = (16, 8);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let px = if x < 8 { [0, 100, 200] } else { [100, 100, 0] };
                rgb[(y * w + x) * 3..][..3].copy_from_slice(&px);
            }
        }
        let m = net_input(&rgb, w, h).unwrap();
        assert_eq!((m.h, m.w, m.c), (2, 4, 7));
        // Red: mean 50, std 50 -> (0 - 50) / 51 and (100 - 50) / 51; green has std 0.
        let at = |y: usize, x: usize, c: usize| m.data[(y * 4 + x) * 7 + c];
        assert!((at(0, 0, 0) + 50.0 / 51.0).abs() < 1e-6);
        assert!((at(0, 3, 0) - 50.0 / 51.0).abs() < 1e-6);
        assert_eq!(at(1, 1, 1), 0.0);
        assert!((at(0, 0, 5) - 200.0 / 255.0).abs() < 1e-6);
        assert_eq!((at(0, 2, 6), at(1, 2, 6)), (0.0, 1.0));
        assert!(net_input(&rgb, 3, 8).is_none(), "too narrow for one tile");
        assert!(net_input(&rgb[..10], 16, 8).is_none(), "too few bytes");
    }

    /// The input as first written (and as the networks in the model files were trained on):
    /// f64 sums of the tile means, a division per raw value.
    fn reference_input(rgb: &[u8], width: usize, height: usize) -> Map {
        let (w4, h4) = (width / IN_SCALE, height / IN_SCALE);
        let mut out = Map::zeros(h4, w4, INPUT_PLANES);
        let (mut sum, mut sq) = ([0f64; 3], [0f64; 3]);
        for y in 0..h4 {
            for x in 0..w4 {
                let mut acc = [0u32; 3];
                for dy in 0..IN_SCALE {
                    let row = &rgb[((IN_SCALE * y + dy) * width + IN_SCALE * x) * 3..][..12];
                    for px in row.chunks_exact(3) {
                        for c in 0..3 {
                            acc[c] += px[c] as u32;
                        }
                    }
                }
                let o = &mut out.data[(y * w4 + x) * INPUT_PLANES..][..INPUT_PLANES];
                for c in 0..3 {
                    let v = acc[c] as f32 / 16.0;
                    o[3 + c] = v;
                    sum[c] += v as f64;
                    sq[c] += v as f64 * v as f64;
                }
                o[6] = if h4 > 1 {
                    y as f32 / (h4 - 1) as f32
                } else {
                    0.0
                };
            }
        }
        let n = (w4 * h4) as f64;
        let mean = sum.map(|s| s / n);
        let inv = [0, 1, 2].map(|c| 1.0 / ((sq[c] / n - mean[c] * mean[c]).max(0.0).sqrt() + 1.0));
        for o in out.data.chunks_exact_mut(INPUT_PLANES) {
            for c in 0..3 {
                let v = o[3 + c] as f64;
                o[c] = ((v - mean[c]) * inv[c]) as f32;
                o[3 + c] = (v / 255.0) as f32;
            }
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// Integer moments and the lookup give the reference's bits, for any pixels and
        /// sizes, including extreme frames (all 0, all 255) and a reused buffer.
        #[test]
        fn the_input_equals_the_reference_to_the_bit(
            seed in 0u64..u64::MAX,
            // Up to 150 tiles a row: across the input pass's 64-tile chunks.
            w in 4usize..600,
            h in 4usize..40,
            extreme in 0u8..4,
        ) {
            let mut rng = Rng::new(seed);
            let rgb: Vec<u8> = (0..w * h * 3)
                .map(|_| match extreme {
                    0 => 0,
                    1 => 255,
                    _ => rng.below(256) as u8,
                })
                .collect();
            let want = reference_input(&rgb, w, h);
            let mut got = net_input(&[7u8; 64 * 48 * 3], 64, 48).expect("a 64x48 frame"); // reused
            proptest::prop_assert!(net_input_into(&rgb, w, h, &mut got));
            proptest::prop_assert_eq!((got.h, got.w, got.c), (want.h, want.w, want.c));
            let bits = |m: &Map| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            proptest::prop_assert_eq!(bits(&got), bits(&want));
        }
    }

    #[test]
    fn the_target_is_the_grass_share_of_labelled_pixels_weighted_by_the_labelled_share() {
        let (w, h) = (32, 16);
        let mut mask = vec![128u8; w * h];
        // Cell 0: top half grass, a quarter obstacle, a quarter ignored.
        for y in 0..16 {
            for x in 0..16 {
                mask[y * w + x] = if y < 8 {
                    255
                } else if x < 8 {
                    0
                } else {
                    128
                };
            }
        }
        let t = Target::from_mask(&mask, w, h);
        assert_eq!((t.h, t.w), (1, 2));
        assert!((t.grass[0] - 2.0 / 3.0).abs() < 1e-6);
        assert_eq!(t.weight[0], 0.75);
        assert_eq!((t.grass[1], t.weight[1]), (0.0, 0.0), "all ignored");
    }

    #[test]
    fn sampling_at_cell_centres_reads_the_cell_and_interpolates_between() {
        let input = Map::zeros(8, 8, INPUT_PLANES); // a 32x32 frame, logit map 2x2
        let logit = Map {
            h: 2,
            w: 2,
            c: 1,
            data: vec![0.0, 1.0, 2.0, 3.0],
        };
        // Pixel 8 is the centre of cell 0 ((8 + 0.5) / 16 - 0.5 = 0.03; ~cell 0).
        assert!((sample_at(&logit, &input, 7, 7) - 0.0).abs() < 1e-6);
        assert!((sample_at(&logit, &input, 24, 7) - 1.0).abs() < 0.04);
        // Half-way between the cells: x = 15.5 is not a pixel; 15 and 16 straddle 0.5.
        let mid = sample_at(&logit, &input, 16, 16);
        assert!((mid - (0.0 + 1.0 + 2.0 + 3.0) / 4.0).abs() < 0.1, "{mid}");
        // Past the last centre it clamps.
        assert_eq!(sample_at(&logit, &input, 31, 31), 3.0);
    }

    /// The hand-written backward pass against central differences of the loss, along four
    /// random directions in each parameter group (a directional derivative sums many
    /// components, so f32 rounding in the loss does not swamp it). A ReLU kink crossed by the
    /// step spoils one side, so the best of the central and the two one-sided differences is
    /// compared; a wrong term is off on every side.
    #[test]
    fn the_backward_pass_agrees_with_finite_differences() {
        let mut rng = Rng::new(7);
        let inputs: Vec<Map> = (0..2)
            .map(|_| random_map(16, 24, INPUT_PLANES, &mut rng))
            .collect();
        let targets: Vec<Target> = (0..2).map(|_| random_target(4, 6, &mut rng)).collect();
        let refs: Vec<&Target> = targets.iter().collect();
        let mut t = Trainer::new(Net::init(3));
        let (_, grad) = t.loss_and_gradient(inputs.clone(), &refs);
        let mut groups = vec![
            ("stem weights", Layout::STEM_W..Layout::STEM_GAMMA),
            ("stem batch norm", Layout::STEM_GAMMA..Layout::FIRST_STAGE),
        ];
        for i in 0..STAGES.len() {
            let s = Layout::stage(i);
            groups.push(("depthwise", s.dw..s.pw));
            groups.push(("pointwise", s.pw..s.gamma));
            groups.push(("batch norm", s.gamma..s.beta + WIDTH));
        }
        groups.push(("head", Layout::head()..Layout::len()));
        let loss_at = |params: Vec<f32>| -> f64 {
            let mut tr = Trainer::new(Net {
                params,
                ..t.net.clone()
            });
            tr.loss_and_gradient(inputs.clone(), &refs).0
        };
        let mut errors = Vec::new();
        for (name, range) in groups.iter().cycle().take(groups.len() * 4) {
            let dir: Vec<f32> = range.clone().map(|_| rng.symmetric(1.0)).collect();
            let analytic: f64 = range
                .clone()
                .zip(&dir)
                .map(|(i, &d)| grad[i] as f64 * d as f64)
                .sum();
            let eps = 1e-4f32;
            let shifted = |sign: f32| {
                let mut p = t.net.params.clone();
                for (i, &d) in range.clone().zip(&dir) {
                    p[i] += sign * eps * d;
                }
                loss_at(p)
            };
            let (up, here, down) = (shifted(1.0), loss_at(t.net.params.clone()), shifted(-1.0));
            let e = eps as f64;
            // A kink crossed on one side spoils the central difference but not the other
            // side's one-sided difference, which then equals the gradient at this point.
            let numeric = [(up - down) / (2.0 * e), (up - here) / e, (here - down) / e];
            let err = numeric
                .iter()
                .map(|n| (n - analytic).abs() / analytic.abs().max(1e-2))
                .fold(f64::INFINITY, f64::min);
            assert!(
                err < 0.05,
                "{name} [{range:?}]: analytic {analytic:.6}, numeric {numeric:?}"
            );
            errors.push(err);
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(mean < 0.01, "mean relative error {mean}");
    }

    #[test]
    fn inference_with_the_batchs_statistics_equals_the_training_pass() {
        let mut rng = Rng::new(11);
        let inputs: Vec<Map> = (0..2)
            .map(|_| random_map(24, 16, INPUT_PLANES, &mut rng))
            .collect();
        let mut t = Trainer::new(Net::init(5));
        let (logits, cache) = t.forward_train(inputs.clone());
        for layer in 0..=STAGES.len() {
            let (at, c) = Layout::bn_offsets(layer);
            t.net.running_mean[at..at + c].copy_from_slice(&cache.batch_mean[layer]);
            t.net.running_var[at..at + c].copy_from_slice(&cache.batch_var[layer]);
        }
        for (x, trained) in inputs.iter().zip(&logits) {
            let inferred = t.net.forward(x);
            assert_eq!((inferred.h, inferred.w), (trained.h, trained.w));
            for (a, b) in trained.data.iter().zip(&inferred.data) {
                assert!((a - b).abs() < 1e-4 * (1.0 + a.abs()), "{a} vs {b}");
            }
        }
    }

    #[test]
    fn training_separates_a_textured_half_from_a_flat_half() {
        // Frames 64x32 with grass (noisy green) on a random side and grey on the other.
        let mut rng = Rng::new(1);
        let examples: Vec<Example> = (0..6)
            .map(|i| {
                let (w, h) = (64, 32);
                let left_grass = i % 2 == 0;
                let mut rgb = vec![0u8; w * h * 3];
                let mut mask = vec![0u8; w * h];
                for y in 0..h {
                    for x in 0..w {
                        let grass = (x < w / 2) == left_grass;
                        let v = rng.below(120) as u8;
                        let px = if grass {
                            [20 + v / 3, 60 + v, 10 + v / 4]
                        } else {
                            [120, 121, 122]
                        };
                        rgb[(y * w + x) * 3..][..3].copy_from_slice(&px);
                        mask[y * w + x] = if grass { 255 } else { 0 };
                    }
                }
                Example {
                    input: net_input(&rgb, w, h).unwrap(),
                    target: Target::from_mask(&mask, w, h),
                }
            })
            .collect();
        let mut t = Trainer::new(Net::init(2));
        let params = TrainParams {
            epochs: 30,
            batch: 3,
            max_lr: 1e-2,
            ..TrainParams::default()
        };
        let refs: Vec<&Example> = examples.iter().collect();
        let losses = t.train(&refs, &params);
        assert!(
            losses.last().unwrap() < &(losses[0] * 0.5),
            "loss {losses:?}"
        );
        for e in &examples {
            let logit = t.net.forward(&e.input);
            for (i, &z) in logit.data.iter().enumerate() {
                let truth = e.target.grass[i] > 0.5;
                assert_eq!(z > 0.0, truth, "cell {i}: logit {z}");
            }
        }
    }

    #[test]
    fn the_avx2_build_of_every_layer_gives_the_same_bits_as_the_plain_build() {
        let mut rng = Rng::new(21);
        for (h, w) in [(9, 13), (16, 24), (5, 3)] {
            let x = random_map(h, w, INPUT_PLANES, &mut rng);
            let ws: Vec<f32> = (0..TAPS * INPUT_PLANES * STEM)
                .map(|_| rng.symmetric(1.0))
                .collect();
            let z = conv_stem(&x, &ws);
            assert_eq!(z, conv_stem_plain(&x, &ws));
            let (mut d1, mut d2) = (vec![0f32; ws.len()], vec![0f32; ws.len()]);
            conv_stem_backward(&x, &z, &mut d1);
            conv_stem_backward_plain(&x, &z, &mut d2);
            assert_eq!(d1, d2);
            for (stride, dilation) in STAGES {
                let wd: Vec<f32> = (0..TAPS * STEM).map(|_| rng.symmetric(1.0)).collect();
                let a = depthwise(&z, &wd, stride, dilation);
                assert_eq!(a, depthwise_plain(&z, &wd, stride, dilation));
                let (mut d1, mut d2) = (vec![0f32; wd.len()], vec![0f32; wd.len()]);
                let g1 = depthwise_backward(&z, &a, &wd, &mut d1, stride, dilation);
                let g2 = depthwise_backward_plain(&z, &a, &wd, &mut d2, stride, dilation);
                assert_eq!((g1, d1), (g2, d2));
                let wp: Vec<f32> = (0..STEM * WIDTH).map(|_| rng.symmetric(1.0)).collect();
                let y = pointwise(&a, &wp, WIDTH);
                assert_eq!(y, pointwise_plain(&a, &wp, WIDTH));
                let (mut d1, mut d2) = (vec![0f32; wp.len()], vec![0f32; wp.len()]);
                let g1 = pointwise_backward(&a, &y, &wp, &mut d1);
                let g2 = pointwise_backward_plain(&a, &y, &wp, &mut d2);
                assert_eq!((g1, d1), (g2, d2));
            }
        }
    }

    #[test]
    fn the_one_cycle_schedule_warms_up_then_anneals() {
        let (lr0, b0) = one_cycle(0, 100, 3e-3);
        assert!((lr0 - 3e-3 / 25.0).abs() < 1e-9 && (b0 - 0.95).abs() < 1e-6);
        let (peak, bp) = one_cycle(29, 100, 3e-3);
        assert!((peak - 3e-3).abs() < 1e-7 && (bp - 0.85).abs() < 1e-6);
        let (end, be) = one_cycle(99, 100, 3e-3);
        assert!((end - 3e-3 / 25e4).abs() < 1e-10 && (be - 0.95).abs() < 1e-6);
    }

    #[test]
    fn a_network_of_the_wrong_size_or_with_non_finite_values_is_refused() {
        let mut n = Net::init(0);
        assert!(n.validate().is_ok());
        n.params.pop();
        let short = format!("params has {} values", n.params.len());
        assert!(n.validate().unwrap_err().contains(&short));
        let mut n = Net::init(0);
        n.running_var[3] = f32::NAN;
        assert!(n.validate().unwrap_err().contains("running_var[3]"));
        let mut n = Net::init(0);
        n.params[7] = 3e38;
        let e = n.validate().unwrap_err();
        assert!(
            e.contains("params[7] = 300000000000000000000000000000000000000"),
            "{e}"
        );
    }

    #[test]
    fn a_term_of_one_network_is_written_as_net_and_an_ensemble_as_nets() {
        let one = NetworkTerm::single(0.5, Net::init(0));
        let json = serde_json::to_value(&one).unwrap();
        assert!(
            json.get("net").is_some() && json.get("nets").is_none(),
            "{json}"
        );
        assert_eq!(serde_json::from_value::<NetworkTerm>(json).unwrap(), one);

        let two = NetworkTerm {
            blend: 0.5,
            nets: vec![Net::init(0), Net::init(1)],
        };
        let json = serde_json::to_value(&two).unwrap();
        assert!(json.get("net").is_none(), "{json}");
        assert_eq!(json["nets"].as_array().map(Vec::len), Some(2));
        assert_eq!(
            serde_json::from_value::<NetworkTerm>(json.clone()).unwrap(),
            two
        );

        // Both keys, or neither, or an empty list: refused, naming the keys.
        let mut both = json.clone();
        both["net"] = serde_json::to_value(Net::init(2)).unwrap();
        let e = serde_json::from_value::<NetworkTerm>(both)
            .unwrap_err()
            .to_string();
        assert!(e.contains("both `net` and `nets`"), "{e}");
        for nets in [None, Some(serde_json::json!([]))] {
            let mut none = serde_json::json!({ "blend": 0.5 });
            if let Some(n) = nets {
                none["nets"] = n;
            }
            let e = serde_json::from_value::<NetworkTerm>(none)
                .unwrap_err()
                .to_string();
            assert!(e.contains("has no network"), "{e}");
        }
        // More members than train makes: each costs a pass over every frame.
        let mut many = json.clone();
        let five = vec![serde_json::to_value(Net::init(0)).unwrap(); MAX_MEMBERS + 1];
        many["nets"] = serde_json::Value::Array(five);
        let e = serde_json::from_value::<NetworkTerm>(many)
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds 5 networks, more than 4"), "{e}");
        // A bad member is named by its index.
        let mut bad = two;
        bad.nets[1].running_var[4] = -1.0;
        let e = bad.validate().unwrap_err();
        assert!(
            e.contains("classifier.network.nets[1].running_var[4] is negative"),
            "{e}"
        );
    }

    #[test]
    fn the_reference_of_an_ensemble_is_the_mean_of_its_networks_maps() {
        let input = Map {
            h: 12,
            w: 16,
            c: INPUT_PLANES,
            data: (0..12 * 16 * INPUT_PLANES)
                .map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0)
                .collect(),
        };
        let (a, b) = (Net::init(3), Net::init(4));
        let (ma, mb) = (a.forward(&input), b.forward(&input));
        let term = NetworkTerm {
            blend: 0.5,
            nets: vec![a.clone(), b],
        };
        let mean = term.forward(&input);
        assert_eq!((mean.h, mean.w, mean.c), (ma.h, ma.w, 1));
        for ((m, x), y) in mean.data.iter().zip(&ma.data).zip(&mb.data) {
            assert!(
                (m - (x + y) / 2.0).abs() <= 1e-6 * x.abs().max(1.0),
                "{m} vs {x}, {y}"
            );
        }
        assert!(ma.data != mb.data, "two seeds, two networks");
        // One network: its own map, to the bit.
        assert_eq!(NetworkTerm::single(0.5, a).forward(&input).data, ma.data);
    }

    #[test]
    fn a_logit_that_overflowed_blends_to_not_grass() {
        let term = NetworkTerm::single(0.5, Net::init(0));
        let mut scores = [1.0, 1.0, 1.0, 1.0];
        term.blend_into(
            &[2.0, f32::INFINITY, f32::NAN, f32::NEG_INFINITY],
            &mut scores,
        );
        assert_eq!(scores[0], 1.5);
        assert!(
            scores[1..].iter().all(|&s| s == f32::NEG_INFINITY),
            "{scores:?}"
        );
    }
}
