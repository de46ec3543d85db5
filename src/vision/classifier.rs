//! Block classifiers over a feature vector (issue 7): each one trains from labelled blocks and
//! maps one block's features to a *grass score* (higher = more grass-like). The decision
//! threshold is not part of a classifier: it is an operating point chosen on validation data for
//! a target grass recall ([`super::operating_point`]), so every classifier is compared the same
//! way (same blocks, same recall target) and re-calibrated per camera without retraining.
//!
//! Kinds (all serde-serialisable, deterministic to train):
//! - [`Mahalanobis`]: score = −d², the squared Mahalanobis distance to the grass class
//!   (the thesis's chapter 5.2 remedy: one multivariate box instead of one ±kσ box per statistic);
//! - [`GaussianRatio`]: score = log N(x; grass) − log N(x; not grass), a two-class Gaussian
//!   likelihood ratio (quadratic discriminant);
//! - [`Logistic`]: linear logistic regression trained by Newton/IRLS with L2, optionally with
//!   class-balanced weights;
//! - [`Trees`]: small gradient-boosted regression trees on the logistic loss, exact greedy splits
//!   (every distinct value is a candidate) grown level by level from presorted columns.
//!
//! The thesis vote itself is not re-implemented here: it is `vision`'s own code and enters the
//! comparison through that module.
//!
//! A classifier reads only its own `features` (indices into the block's full feature row) and
//! standardises them with the training mean and spread, so one row layout serves all kinds.
//! Scoring allocates nothing (stack buffers of [`MAX_DIM`]).
//!
//! A [`BlockClassifier`] may also carry a network that sees the whole frame
//! ([`super::net::NetworkTerm`], one network or the mean of several): its logit at each
//! block's centre is averaged with the
//! classifier's score before the neighbour spread, in the pipeline ([`LearnedPath`]) and in
//! training ([`BlockSet::scores`], [`learn_kfold`]) alike.
//!
//! Last, a [`BlockClassifier`]'s grass envelope ([`super::envelope`]) makes a block whose own
//! colour or texture lies outside every training grass block's an obstacle (score `-inf`),
//! after the spread, in both places too; each fold's out-of-fold scores use the envelope of
//! that fold's training frames, so the threshold is chosen on what the veto really costs.

use std::ops::Range;
use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::envelope::{Checker, GrassEnvelope};
use super::net::{self, Example, NetworkTerm};
use super::net_infer::{Kernels, NetRunner};

/// Most features one classifier may use (stack buffers in scoring).
pub const MAX_DIM: usize = 192;

/// Why a classifier could not be trained.
#[derive(Debug, thiserror::Error)]
pub enum ClassifierError {
    #[error("need at least {need} {class} samples to train {kind}, got {got}")]
    TooFewSamples {
        kind: &'static str,
        class: &'static str,
        need: usize,
        got: usize,
    },
    #[error("{kind}: {what} is not positive definite even after regularisation")]
    Singular {
        kind: &'static str,
        what: &'static str,
    },
    #[error("feature index {index} is outside the {dim}-wide feature rows")]
    FeatureIndex { index: usize, dim: usize },
    #[error("{n} features selected, at most {MAX_DIM} supported")]
    TooManyFeatures { n: usize },
    #[error("{rows} labels for {samples} feature rows")]
    Shape { rows: usize, samples: usize },
}

/// A labelled set of blocks: row-major features (`x.len() == n * dim`) and grass labels.
#[derive(Clone, Copy, Debug)]
pub struct Samples<'a> {
    pub x: &'a [f32],
    pub dim: usize,
    pub grass: &'a [bool],
}

impl<'a> Samples<'a> {
    /// # Errors
    /// [`ClassifierError::Shape`] when the lengths disagree.
    pub fn new(x: &'a [f32], dim: usize, grass: &'a [bool]) -> Result<Self, ClassifierError> {
        if dim == 0 || x.len() != grass.len() * dim {
            return Err(ClassifierError::Shape {
                rows: grass.len(),
                samples: x.len() / dim.max(1),
            });
        }
        Ok(Self { x, dim, grass })
    }

    pub fn len(&self) -> usize {
        self.grass.len()
    }

    pub fn is_empty(&self) -> bool {
        self.grass.is_empty()
    }

    pub fn row(&self, i: usize) -> &'a [f32] {
        &self.x[i * self.dim..(i + 1) * self.dim]
    }
}

/// Per-feature centring and scaling learnt on the training set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Standardizer {
    /// Indices into the full feature row.
    pub features: Vec<usize>,
    pub mean: Vec<f32>,
    /// 1 / standard deviation (1 for a constant feature).
    pub inv_std: Vec<f32>,
}

impl Standardizer {
    /// # Errors
    /// [`ClassifierError::FeatureIndex`] / [`ClassifierError::TooManyFeatures`].
    pub fn fit(s: &Samples<'_>, features: &[usize]) -> Result<Self, ClassifierError> {
        if features.len() > MAX_DIM {
            return Err(ClassifierError::TooManyFeatures { n: features.len() });
        }
        if let Some(&index) = features.iter().find(|&&f| f >= s.dim) {
            return Err(ClassifierError::FeatureIndex { index, dim: s.dim });
        }
        let n = s.len().max(1) as f64;
        let mut mean = vec![0f64; features.len()];
        let mut sq = vec![0f64; features.len()];
        for i in 0..s.len() {
            let row = s.row(i);
            for (j, &f) in features.iter().enumerate() {
                let v = row[f] as f64;
                mean[j] += v;
                sq[j] += v * v;
            }
        }
        let mut inv_std = vec![1f32; features.len()];
        for j in 0..features.len() {
            mean[j] /= n;
            let var = (sq[j] / n - mean[j] * mean[j]).max(0.0);
            if var > 1e-12 {
                inv_std[j] = (1.0 / var.sqrt()) as f32;
            }
        }
        Ok(Self {
            features: features.to_vec(),
            mean: mean.into_iter().map(|m| m as f32).collect(),
            inv_std,
        })
    }

    pub fn dim(&self) -> usize {
        self.features.len()
    }

    /// Writes the standardised selected features of `row` into `z[..dim]`.
    #[inline]
    pub fn apply(&self, row: &[f32], z: &mut [f64]) {
        for (j, &f) in self.features.iter().enumerate() {
            z[j] = ((row[f] - self.mean[j]) * self.inv_std[j]) as f64;
        }
    }
}

/// A Gaussian (mean, inverse covariance, log-determinant) in standardised feature space.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gaussian {
    pub mean: Vec<f64>,
    /// Row-major inverse of the (regularised) covariance.
    pub inv_cov: Vec<f64>,
    pub log_det: f64,
}

impl Gaussian {
    /// Fits mean and covariance (+ `ridge`·I) of the standardised rows whose label is `class`.
    fn fit(
        s: &Samples<'_>,
        st: &Standardizer,
        class: bool,
        ridge: f64,
        kind: &'static str,
    ) -> Result<Self, ClassifierError> {
        let d = st.dim();
        let mut z = [0f64; MAX_DIM];
        let mut mean = DVector::<f64>::zeros(d);
        let mut n = 0usize;
        for i in 0..s.len() {
            if s.grass[i] == class {
                st.apply(s.row(i), &mut z);
                for j in 0..d {
                    mean[j] += z[j];
                }
                n += 1;
            }
        }
        if n < d + 2 {
            return Err(ClassifierError::TooFewSamples {
                kind,
                class: if class { "grass" } else { "not-grass" },
                need: d + 2,
                got: n,
            });
        }
        mean /= n as f64;
        let mut cov = DMatrix::<f64>::zeros(d, d);
        for i in 0..s.len() {
            if s.grass[i] == class {
                st.apply(s.row(i), &mut z);
                for a in 0..d {
                    let da = z[a] - mean[a];
                    for b in a..d {
                        cov[(a, b)] += da * (z[b] - mean[b]);
                    }
                }
            }
        }
        for a in 0..d {
            for b in a..d {
                let v = cov[(a, b)] / (n - 1) as f64;
                cov[(a, b)] = v;
                cov[(b, a)] = v;
            }
            cov[(a, a)] += ridge;
        }
        Self::from_mean_cov(mean.as_slice().to_vec(), &cov, kind)
    }

    /// A Gaussian from a known mean and covariance (row-major `d`x`d`).
    ///
    /// # Errors
    /// [`ClassifierError::Singular`] when `cov` is not positive definite.
    pub fn from_mean_cov(
        mean: Vec<f64>,
        cov: &DMatrix<f64>,
        kind: &'static str,
    ) -> Result<Self, ClassifierError> {
        let chol = cov.clone().cholesky().ok_or(ClassifierError::Singular {
            kind,
            what: "covariance",
        })?;
        let log_det = 2.0 * chol.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
        let inv = chol.inverse();
        let d = mean.len();
        let mut inv_cov = vec![0f64; d * d];
        for a in 0..d {
            for b in 0..d {
                inv_cov[a * d + b] = inv[(a, b)];
            }
        }
        Ok(Self {
            mean,
            inv_cov,
            log_det,
        })
    }

    /// Squared Mahalanobis distance of the standardised vector `z` to this Gaussian.
    #[inline]
    pub fn mahalanobis2(&self, z: &[f64]) -> f64 {
        let d = self.mean.len();
        let mut diff = [0f64; MAX_DIM];
        for j in 0..d {
            diff[j] = z[j] - self.mean[j];
        }
        let mut acc = 0.0;
        for a in 0..d {
            let row = &self.inv_cov[a * d..(a + 1) * d];
            let mut t = 0.0;
            for b in 0..d {
                t += row[b] * diff[b];
            }
            acc += diff[a] * t;
        }
        acc
    }

    /// Log density up to the constant −d/2·ln 2π shared by every Gaussian of the same dimension.
    #[inline]
    pub fn log_density(&self, z: &[f64]) -> f64 {
        -0.5 * (self.mahalanobis2(z) + self.log_det)
    }
}

/// Score = −(squared Mahalanobis distance to grass).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mahalanobis {
    pub standardizer: Standardizer,
    pub grass: Gaussian,
}

/// Score = log N(x; grass) − log N(x; not grass).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaussianRatio {
    pub standardizer: Standardizer,
    pub grass: Gaussian,
    pub other: Gaussian,
}

/// Score = bias + w·z (the logit of P(grass)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Logistic {
    pub standardizer: Standardizer,
    pub weights: Vec<f64>,
    pub bias: f64,
    /// L2 strength used in training (provenance).
    pub l2: f64,
}

/// A node of a tree while it is grown: a split (`x[feature] < threshold` goes left) or a
/// leaf (`feature == None`).
#[derive(Clone, Debug, PartialEq)]
struct TreeNode {
    /// Position in the standardizer's feature list; `None` for a leaf.
    feature: Option<u16>,
    threshold: f32,
    left: u32,
    right: u32,
    value: f32,
}

/// Score = base + Σ over trees of the leaf reached (a logit).
///
/// Stored as complete binary trees of `depth` levels in heap order (node k has children
/// 2k+1, 2k+2): a leaf grown above the last level is padded by a split that always goes left
/// (threshold `f32::MAX`) onto copies of its value. Scoring is then branch-free: `depth` comparisons
/// per tree, `k = 2k + 1 + (x >= t)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trees {
    /// Only `features` is used; trees split on raw values (no scaling needed), so mean = 0 and
    /// inv_std = 1.
    pub standardizer: Standardizer,
    pub base: f64,
    pub depth: usize,
    /// Per tree, `2^depth − 1` split nodes: index into the full feature row.
    pub split_feature: Vec<u16>,
    /// Per tree, `2^depth − 1` thresholds: `x >= threshold` goes right.
    pub split_threshold: Vec<f32>,
    /// Per tree, `2^depth` leaf values (learning rate included).
    pub leaf: Vec<f32>,
    pub params: TreeParams,
}

/// The minimum child hessian [`Trees::train`] applies to `n` samples: `min_child_hessian`,
/// capped at [`MIN_CHILD_FRACTION`] of `n / 4` (the hessian of `n` samples at p = ½). The
/// 5 of the default binds only below 2 000 blocks; a larger minimum (40 or 80 were tried in the
/// study) suits tens of thousands of blocks (ycor-dev: the cap is 100 or more) but on a few
/// labelled frames (a new camera, the synthetic sets of the tests) would forbid every split,
/// and the cap keeps the trees learning there.
pub fn effective_min_child_hessian(min_child_hessian: f64, n: usize) -> f64 {
    min_child_hessian.min(MIN_CHILD_FRACTION * n as f64 / 4.0)
}

/// See [`effective_min_child_hessian`].
pub const MIN_CHILD_FRACTION: f64 = 0.01;

/// Rows that walk the trees together in [`Trees::score_rows`].
pub const TREE_LANES: usize = 8;

/// Hyper-parameters of [`Trees`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeParams {
    pub rounds: usize,
    pub depth: usize,
    pub learning_rate: f64,
    /// L2 on leaf values (XGBoost's λ).
    pub lambda: f64,
    /// Minimum hessian sum in a child.
    pub min_child_hessian: f64,
}

impl Default for TreeParams {
    fn default() -> Self {
        // Chosen by grouped 5-fold cross-validation over the ycor-dev train + validation frames
        // (accuracy_study --cv 1; pooled out-of-fold obstacle recall at 95 % grass recall).
        // At subsample 2: depth 3 x 80 rounds at 0.2 0.668, depth 4 x 120 at 0.1 0.685 (the
        // 2026-12-16 default), depth 6 x 150 0.707. Deeper trees were the only lever that
        // moved the figure, but at subsample 2 their scoring broke the 1 ms budget. At
        // subsample 4 (DEFAULT_SUBSAMPLE) the features cost a quarter as much and lose nothing
        // measurable (depth 4 x 120: 0.680, depth 6 x 150: 0.700; subsample 3: 0.684 / 0.700),
        // which pays for depth 6 x 150 with a min child hessian of 80: the whole step is faster
        // than the depth-4 default at subsample 2 in the same runs.
        Self {
            rounds: 150,
            depth: 6,
            learning_rate: 0.1,
            lambda: 1.0,
            min_child_hessian: 80.0,
        }
    }
}

/// Any block classifier.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Classifier {
    Mahalanobis(Mahalanobis),
    GaussianRatio(GaussianRatio),
    Logistic(Logistic),
    Trees(Trees),
}

impl Classifier {
    /// Grass score of one block's full feature row (higher = more grass). No allocation.
    #[inline]
    pub fn score(&self, row: &[f32]) -> f32 {
        match self {
            Classifier::Mahalanobis(m) => m.score(row),
            Classifier::GaussianRatio(m) => m.score(row),
            Classifier::Logistic(m) => m.score(row),
            Classifier::Trees(m) => m.score(row),
        }
    }

    /// Kebab-case kind name as in the model file.
    pub fn kind(&self) -> &'static str {
        match self {
            Classifier::Mahalanobis(_) => "mahalanobis",
            Classifier::GaussianRatio(_) => "gaussian-ratio",
            Classifier::Logistic(_) => "logistic",
            Classifier::Trees(_) => "trees",
        }
    }

    /// The feature indices this classifier reads.
    pub fn features(&self) -> &[usize] {
        match self {
            Classifier::Mahalanobis(m) => &m.standardizer.features,
            Classifier::GaussianRatio(m) => &m.standardizer.features,
            Classifier::Logistic(m) => &m.standardizer.features,
            Classifier::Trees(m) => &m.standardizer.features,
        }
    }

    /// Scores every row of a row-major matrix into `out` (as [`score`](Self::score) row by
    /// row; trees walk [`TREE_LANES`] rows at once, bit-identical). No allocation.
    pub fn score_all(&self, x: &[f32], dim: usize, out: &mut [f32]) {
        match self {
            Classifier::Trees(t) => t.score_rows(x, dim, out),
            _ => {
                for (o, row) in out.iter_mut().zip(x.chunks_exact(dim)) {
                    *o = self.score(row);
                }
            }
        }
    }
}

/// Ridge added to covariances in standardised units: keeps near-collinear features (e.g. the
/// histogram bins that sum to one) invertible; 1e-3 of a unit variance barely moves distances.
pub const COV_RIDGE: f64 = 1e-3;

impl Mahalanobis {
    /// # Errors
    /// Too few grass samples, a bad feature index, or a singular covariance.
    pub fn train(s: &Samples<'_>, features: &[usize]) -> Result<Self, ClassifierError> {
        let standardizer = Standardizer::fit(s, features)?;
        let grass = Gaussian::fit(s, &standardizer, true, COV_RIDGE, "mahalanobis")?;
        Ok(Self {
            standardizer,
            grass,
        })
    }

    #[inline]
    pub fn score(&self, row: &[f32]) -> f32 {
        let mut z = [0f64; MAX_DIM];
        self.standardizer.apply(row, &mut z);
        -self.grass.mahalanobis2(&z) as f32
    }
}

impl GaussianRatio {
    /// # Errors
    /// Too few samples of either class, a bad feature index, or a singular covariance.
    pub fn train(s: &Samples<'_>, features: &[usize]) -> Result<Self, ClassifierError> {
        let standardizer = Standardizer::fit(s, features)?;
        let grass = Gaussian::fit(s, &standardizer, true, COV_RIDGE, "gaussian-ratio")?;
        let other = Gaussian::fit(s, &standardizer, false, COV_RIDGE, "gaussian-ratio")?;
        Ok(Self {
            standardizer,
            grass,
            other,
        })
    }

    #[inline]
    pub fn score(&self, row: &[f32]) -> f32 {
        let mut z = [0f64; MAX_DIM];
        self.standardizer.apply(row, &mut z);
        (self.grass.log_density(&z) - self.other.log_density(&z)) as f32
    }
}

fn sigmoid(t: f64) -> f64 {
    1.0 / (1.0 + (-t).exp())
}

fn class_counts(s: &Samples<'_>) -> (usize, usize) {
    let g = s.grass.iter().filter(|&&g| g).count();
    (g, s.len() - g)
}

fn check_both_classes(
    s: &Samples<'_>,
    kind: &'static str,
) -> Result<(usize, usize), ClassifierError> {
    let (g, o) = class_counts(s);
    if g == 0 || o == 0 {
        return Err(ClassifierError::TooFewSamples {
            kind,
            class: if g == 0 { "grass" } else { "not-grass" },
            need: 1,
            got: 0,
        });
    }
    Ok((g, o))
}

impl Logistic {
    /// Newton/IRLS on the L2-penalised log-likelihood (intercept not penalised). With
    /// `balanced`, each class carries half the total weight. Deterministic: a fixed start (0),
    /// at most 50 Newton steps, stop when the step is below 1e-8.
    ///
    /// # Errors
    /// A class missing, a bad feature index, or a singular Hessian.
    pub fn train(
        s: &Samples<'_>,
        features: &[usize],
        l2: f64,
        balanced: bool,
    ) -> Result<Self, ClassifierError> {
        let (ng, no) = check_both_classes(s, "logistic")?;
        let standardizer = Standardizer::fit(s, features)?;
        let d = standardizer.dim();
        let p = d + 1;
        let n = s.len();
        let (wg, wo) = if balanced {
            (n as f64 / (2.0 * ng as f64), n as f64 / (2.0 * no as f64))
        } else {
            (1.0, 1.0)
        };
        // Design matrix with a trailing 1 for the intercept.
        let mut xs = vec![0f64; n * p];
        let mut z = [0f64; MAX_DIM];
        for i in 0..n {
            standardizer.apply(s.row(i), &mut z);
            xs[i * p..i * p + d].copy_from_slice(&z[..d]);
            xs[i * p + d] = 1.0;
        }
        let mut beta = DVector::<f64>::zeros(p);
        for _ in 0..50 {
            let mut grad = DVector::<f64>::zeros(p);
            let mut hess = DMatrix::<f64>::zeros(p, p);
            for i in 0..n {
                let xi = &xs[i * p..(i + 1) * p];
                let t: f64 = xi.iter().zip(beta.iter()).map(|(a, b)| a * b).sum();
                let pr = sigmoid(t);
                let (y, w) = if s.grass[i] { (1.0, wg) } else { (0.0, wo) };
                let r = w * (y - pr);
                let h = w * pr * (1.0 - pr);
                for a in 0..p {
                    grad[a] += r * xi[a];
                    let ha = h * xi[a];
                    for b in a..p {
                        hess[(a, b)] += ha * xi[b];
                    }
                }
            }
            for a in 0..p {
                for b in 0..a {
                    hess[(a, b)] = hess[(b, a)];
                }
                if a < d {
                    grad[a] -= l2 * beta[a];
                    hess[(a, a)] += l2;
                }
            }
            hess[(d, d)] += 1e-9;
            let step = hess.cholesky().ok_or(ClassifierError::Singular {
                kind: "logistic",
                what: "Hessian",
            })?;
            let delta = step.solve(&grad);
            beta += &delta;
            if delta.amax() < 1e-8 {
                break;
            }
        }
        Ok(Self {
            standardizer,
            weights: beta.as_slice()[..d].to_vec(),
            bias: beta[d],
            l2,
        })
    }

    #[inline]
    pub fn score(&self, row: &[f32]) -> f32 {
        let mut z = [0f64; MAX_DIM];
        self.standardizer.apply(row, &mut z);
        let mut t = self.bias;
        for (w, v) in self.weights.iter().zip(&z) {
            t += w * v;
        }
        t as f32
    }
}

/// Writes grown tree `nodes` (rooted at `node`) into heap slot `k` of a complete tree.
#[allow(clippy::too_many_arguments)] // a private recursive helper over one tree's arrays
fn fill_heap(
    nodes: &[TreeNode],
    node: usize,
    k: usize,
    level: usize,
    depth: usize,
    features: &[usize],
    feat: &mut [u16],
    thr: &mut [f32],
    leaf: &mut [f32],
) {
    let internal = (1usize << depth) - 1;
    if level == depth {
        leaf[k - internal] = nodes[node].value;
        return;
    }
    let n = &nodes[node];
    let (l, r) = match n.feature {
        Some(j) => {
            feat[k] = features[j as usize] as u16;
            thr[k] = n.threshold;
            (n.left as usize, n.right as usize)
        }
        None => {
            feat[k] = features.first().copied().unwrap_or(0) as u16;
            // f32::MAX, not +inf: JSON has no infinity. Features are bounded far below it.
            thr[k] = f32::MAX;
            (node, node)
        }
    };
    fill_heap(
        nodes,
        l,
        2 * k + 1,
        level + 1,
        depth,
        features,
        feat,
        thr,
        leaf,
    );
    fill_heap(
        nodes,
        r,
        2 * k + 2,
        level + 1,
        depth,
        features,
        feat,
        thr,
        leaf,
    );
}

impl Trees {
    /// Gradient boosting (Newton steps on the logistic loss) of depth-limited trees with exact
    /// greedy splits. Each level scans every selected feature once in presorted order, so a
    /// round costs O(depth · features · samples). Deterministic (ties broken by sample index).
    ///
    /// # Errors
    /// A class missing, or a bad feature index.
    pub fn train(
        s: &Samples<'_>,
        features: &[usize],
        params: TreeParams,
    ) -> Result<Self, ClassifierError> {
        let (ng, no) = check_both_classes(s, "trees")?;
        let mut standardizer = Standardizer::fit(s, features)?;
        standardizer.mean.iter_mut().for_each(|m| *m = 0.0);
        standardizer.inv_std.iter_mut().for_each(|v| *v = 1.0);
        let n = s.len();
        let d = features.len();
        let col = |i: usize, j: usize| s.x[i * s.dim + features[j]];
        let orders: Vec<Vec<u32>> = (0..d)
            .map(|j| {
                let mut o: Vec<u32> = (0..n as u32).collect();
                o.sort_by(|&a, &b| {
                    col(a as usize, j)
                        .total_cmp(&col(b as usize, j))
                        .then(a.cmp(&b))
                });
                o
            })
            .collect();
        let base = (ng as f64 / no as f64).ln();
        let mut f = vec![base; n];
        let mut g = vec![0f64; n];
        let mut h = vec![0f64; n];
        let mut node_of = vec![0u32; n];
        let depth = params.depth.clamp(1, 8);
        let internal = (1usize << depth) - 1;
        let mut split_feature = vec![0u16; internal * params.rounds];
        let mut split_threshold = vec![0f32; internal * params.rounds];
        let mut leaf = vec![0f32; (internal + 1) * params.rounds];
        let lam = params.lambda;
        let min_h = effective_min_child_hessian(params.min_child_hessian, n);
        for round in 0..params.rounds {
            for i in 0..n {
                let p = sigmoid(f[i]);
                let y = if s.grass[i] { 1.0 } else { 0.0 };
                g[i] = p - y;
                h[i] = (p * (1.0 - p)).max(1e-12);
            }
            node_of.iter_mut().for_each(|v| *v = 0);
            let mut nodes = vec![TreeNode {
                feature: None,
                threshold: 0.0,
                left: 0,
                right: 0,
                value: 0.0,
            }];
            let mut level: Vec<usize> = vec![0];
            for _depth in 0..depth {
                let m = nodes.len();
                let mut gs = vec![0f64; m];
                let mut hs = vec![0f64; m];
                for i in 0..n {
                    gs[node_of[i] as usize] += g[i];
                    hs[node_of[i] as usize] += h[i];
                }
                let mut active = vec![false; m];
                for &l in &level {
                    active[l] = true;
                }
                // best: (gain, feature, threshold)
                let mut best: Vec<(f64, usize, f32)> = vec![(0.0, usize::MAX, 0.0); m];
                let mut gl = vec![0f64; m];
                let mut hl = vec![0f64; m];
                let mut last = vec![f32::NAN; m];
                for (j, order) in orders.iter().enumerate() {
                    for &l in &level {
                        gl[l] = 0.0;
                        hl[l] = 0.0;
                        last[l] = f32::NAN;
                    }
                    for &iu in order {
                        let i = iu as usize;
                        let nd = node_of[i] as usize;
                        if !active[nd] {
                            continue;
                        }
                        let v = col(i, j);
                        if !last[nd].is_nan() && v > last[nd] {
                            let (glv, hlv) = (gl[nd], hl[nd]);
                            let (grv, hrv) = (gs[nd] - glv, hs[nd] - hlv);
                            if hlv >= min_h && hrv >= min_h {
                                let gain = glv * glv / (hlv + lam) + grv * grv / (hrv + lam)
                                    - gs[nd] * gs[nd] / (hs[nd] + lam);
                                if gain > best[nd].0 {
                                    best[nd] = (gain, j, last[nd] + (v - last[nd]) / 2.0);
                                }
                            }
                        }
                        gl[nd] += g[i];
                        hl[nd] += h[i];
                        last[nd] = v;
                    }
                }
                let mut next = Vec::new();
                for &l in &level {
                    let (gain, j, thr) = best[l];
                    if j == usize::MAX || gain <= 1e-9 {
                        continue;
                    }
                    let left = nodes.len() as u32;
                    for _ in 0..2 {
                        nodes.push(TreeNode {
                            feature: None,
                            threshold: 0.0,
                            left: 0,
                            right: 0,
                            value: 0.0,
                        });
                    }
                    nodes[l].feature = Some(j as u16);
                    nodes[l].threshold = thr;
                    nodes[l].left = left;
                    nodes[l].right = left + 1;
                    next.push(left as usize);
                    next.push(left as usize + 1);
                }
                if next.is_empty() {
                    break;
                }
                for (i, slot) in node_of.iter_mut().enumerate() {
                    let nd = *slot as usize;
                    if let Some(j) = nodes[nd].feature {
                        *slot = if col(i, j as usize) < nodes[nd].threshold {
                            nodes[nd].left
                        } else {
                            nodes[nd].right
                        };
                    }
                }
                level = next;
            }
            let m = nodes.len();
            let mut gs = vec![0f64; m];
            let mut hs = vec![0f64; m];
            for i in 0..n {
                gs[node_of[i] as usize] += g[i];
                hs[node_of[i] as usize] += h[i];
            }
            for (k, node) in nodes.iter_mut().enumerate() {
                if node.feature.is_none() {
                    node.value = (-params.learning_rate * gs[k] / (hs[k] + lam)) as f32;
                }
            }
            for i in 0..n {
                f[i] += nodes[node_of[i] as usize].value as f64;
            }
            fill_heap(
                &nodes,
                0,
                0,
                0,
                depth,
                features,
                &mut split_feature[round * internal..(round + 1) * internal],
                &mut split_threshold[round * internal..(round + 1) * internal],
                &mut leaf[round * (internal + 1)..(round + 1) * (internal + 1)],
            );
        }
        Ok(Self {
            standardizer,
            base,
            depth,
            split_feature,
            split_threshold,
            leaf,
            params,
        })
    }

    /// Number of trees.
    pub fn rounds(&self) -> usize {
        self.leaf.len() >> self.depth
    }

    /// Scores every row of the row-major matrix `x` (`dim` wide) into `out`, exactly as
    /// [`score`](Self::score) does row by row (same additions in the same order, so
    /// bit-identical). With AVX2, eight rows walk each tree in vector lanes (sixteen with
    /// AVX-512, [`super::fast_trees`]); otherwise, and for the rows left over, [`TREE_LANES`] rows
    /// walk each tree together in scalar code: a tree walk is a chain of dependent loads and
    /// compares, and interleaving independent rows can hide its latency. Rows beyond
    /// `out.len()` or a short last row are left alone.
    pub fn score_rows(&self, x: &[f32], dim: usize, out: &mut [f32]) {
        if dim == 0 {
            return;
        }
        let n = out.len().min(x.len() / dim);
        let start = super::fast_trees::score_rows(self, x, dim, &mut out[..n]);
        self.score_rows_scalar(x, dim, out, start..n);
    }

    /// [`score_rows`](Self::score_rows) without SIMD, for `rows` (all of them `< out.len()`
    /// and complete in `x`): [`TREE_LANES`] rows interleaved, then row by row. Public for the
    /// benchmark that compares it with the vector walk (`benches/vision.rs`).
    pub fn score_rows_scalar(&self, x: &[f32], dim: usize, out: &mut [f32], rows: Range<usize>) {
        let internal = (1usize << self.depth) - 1;
        let n = rows.end;
        let mut start = rows.start;
        while start + TREE_LANES <= n {
            let rows: [&[f32]; TREE_LANES] =
                std::array::from_fn(|l| &x[(start + l) * dim..(start + l + 1) * dim]);
            let mut t = [self.base as f32; TREE_LANES];
            for ((feat, thr), leaf) in self
                .split_feature
                .chunks_exact(internal)
                .zip(self.split_threshold.chunks_exact(internal))
                .zip(self.leaf.chunks_exact(internal + 1))
            {
                let mut k = [0usize; TREE_LANES];
                for _ in 0..self.depth {
                    for (kl, row) in k.iter_mut().zip(&rows) {
                        let v = row.get(feat[*kl] as usize).copied().unwrap_or(f32::NAN);
                        *kl = 2 * *kl + 1 + (v >= thr[*kl]) as usize;
                    }
                }
                for (tl, kl) in t.iter_mut().zip(&k) {
                    *tl += leaf[kl - internal];
                }
            }
            out[start..start + TREE_LANES].copy_from_slice(&t);
            start += TREE_LANES;
        }
        for i in start..n {
            out[i] = self.score(&x[i * dim..(i + 1) * dim]);
        }
    }

    /// Grass score of one row: base + the leaf each tree reaches.
    #[inline]
    pub fn score(&self, row: &[f32]) -> f32 {
        let internal = (1usize << self.depth) - 1;
        let mut t = self.base as f32;
        for ((feat, thr), leaf) in self
            .split_feature
            .chunks_exact(internal)
            .zip(self.split_threshold.chunks_exact(internal))
            .zip(self.leaf.chunks_exact(internal + 1))
        {
            let mut k = 0usize;
            for _ in 0..self.depth {
                let x = row.get(feat[k] as usize).copied().unwrap_or(f32::NAN);
                k = 2 * k + 1 + (x >= thr[k]) as usize;
            }
            t += leaf[k - internal];
        }
        t
    }
}

// ---------------------------------------------------------------------------------------------
// The learned classifier as a stage of the vision pipeline (model file + Segmenter).

use super::features::{
    FeatureConfig, FeatureExtractor, FIRST_CONTEXT_FEATURE, FIRST_PATCH_FEATURE, NUM_FEATURES,
};
use super::operating_point::{OperatingPoint, OperatingPointError};
use super::postfilter::{NeighbourSpread, PostFilter};
use super::VisionError;
use crate::frame::RgbView;

/// Which learned classifier `grassd train --classifier` builds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClassifierKind {
    Mahalanobis,
    GaussianRatio,
    Logistic,
    Trees,
}

impl ClassifierKind {
    /// Parses the kebab-case name used on the command line and in model files.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "mahalanobis" => Some(Self::Mahalanobis),
            "gaussian-ratio" => Some(Self::GaussianRatio),
            "logistic" => Some(Self::Logistic),
            "trees" => Some(Self::Trees),
            _ => None,
        }
    }

    /// The features each kind uses by default: the block's own features (colour, texture,
    /// row, frame-relative; the grid-context features did not pay off in the study), and for
    /// the trees the coarse colour patch around the block ([`super::coarse`]), which they can
    /// pick pixels from (the Gaussian and linear models would need it summarised).
    pub fn default_features(self) -> Vec<usize> {
        let own = 0..FIRST_CONTEXT_FEATURE;
        match self {
            Self::Trees => own.chain(FIRST_PATCH_FEATURE..NUM_FEATURES).collect(),
            _ => own.collect(),
        }
    }

    /// The default features without the image row (feature 0). The row is the strongest
    /// single feature on a forward-looking camera (sky and trees high in the frame) and a
    /// wrong prior on a camera tilted down at the lawn, where every row is ground: a model for
    /// such a camera must be trained on its frames, and without the row unless its geometry
    /// matches the training camera's.
    pub fn features_without_row(self) -> Vec<usize> {
        self.default_features()
            .into_iter()
            .filter(|&f| f != 0)
            .collect()
    }

    /// The neighbour spread trained models of this kind get: on for the trees, whose scores
    /// are log-odds (0 = even odds) and for which it was measured; off for the others.
    pub fn default_spread(self) -> NeighbourSpread {
        match self {
            ClassifierKind::Trees => NeighbourSpread {
                weight: NeighbourSpread::DEFAULT_WEIGHT,
            },
            _ => NeighbourSpread::default(),
        }
    }

    /// Trains this kind on `s` (rows [`NUM_FEATURES`] wide).
    ///
    /// # Errors
    /// As the kind's `train`.
    pub fn train(self, s: &Samples<'_>, features: &[usize]) -> Result<Classifier, ClassifierError> {
        Ok(match self {
            Self::Mahalanobis => Classifier::Mahalanobis(Mahalanobis::train(s, features)?),
            Self::GaussianRatio => Classifier::GaussianRatio(GaussianRatio::train(s, features)?),
            Self::Logistic => {
                Classifier::Logistic(Logistic::train(s, features, LOGISTIC_L2, true)?)
            }
            Self::Trees => Classifier::Trees(Trees::train(s, features, TreeParams::default())?),
        })
    }
}

/// L2 strength of the default logistic model (standardised features; 1.0 was as good as
/// 0.1–10 in the study, so the mildest that keeps IRLS well-conditioned).
pub const LOGISTIC_L2: f64 = 1.0;

/// Default feature subsampling of the learned path: every fourth pixel in x and y. In the
/// study (ycor-dev, 31x31, grouped CV) subsample 2, 3 and 4 gave the same obstacle recall
/// within ±0.007, and 4 cuts the per-pixel work to a sixteenth of full resolution, which pays
/// for deeper trees (see [`TreeParams::default`]). Prewitt still sees full-resolution
/// neighbours of every sampled pixel.
pub const DEFAULT_SUBSAMPLE: usize = 4;

/// A learned block classifier as stored in the model file (`Model::classifier`): how to
/// compute the features, the classifier, the neighbour spread of its scores, its operating
/// point (on spread scores) and the post-filter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlockClassifier {
    pub features: FeatureConfig,
    /// The feature layout the classifier's column indices refer to
    /// ([`super::features::layout_signature`]); a model without it, or with another, is
    /// refused.
    #[serde(default)]
    pub feature_layout: String,
    pub classifier: Classifier,
    /// Absent in model files written before it existed: off.
    #[serde(default)]
    pub spread: NeighbourSpread,
    pub operating_point: OperatingPoint,
    pub postfilter: PostFilter,
    /// The frame-level network averaged into the scores (absent: the classifier alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<NetworkTerm>,
    /// The ranges of the training grass's own features outside which a block is an obstacle
    /// whatever its score ([`super::envelope`]); absent in model files written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub envelope: Option<GrassEnvelope>,
}

impl BlockClassifier {
    /// Checks every value a hand-edited file could break; the reason names the key.
    ///
    /// # Errors
    /// A message naming the offending key.
    pub fn validate(&self) -> Result<(), String> {
        let layout = super::features::layout_signature();
        if self.feature_layout != layout {
            let had = if self.feature_layout.is_empty() {
                "absent (a model file written before grassd recorded it)".to_owned()
            } else {
                format!("{:?}", self.feature_layout)
            };
            return Err(format!(
                "classifier.feature_layout is {had}, this grassd computes \"{layout}\": the classifier's feature columns would not be the ones it was trained on; retrain the model with this grassd"
            ));
        }
        if !(1..=8).contains(&self.features.subsample) {
            return Err(format!(
                "classifier.features.subsample = {} (must be 1..=8)",
                self.features.subsample
            ));
        }
        if !self.operating_point.threshold.is_finite() {
            return Err("classifier.operating_point.threshold must be finite".to_owned());
        }
        if let Some(e) = &self.envelope {
            e.checker()?;
        }
        // Finite: at -inf (a JSON -1e39 becomes one) every isolated cell would be flipped,
        // even one scored -inf, which means "certainly not grass".
        for (key, v) in [
            ("confident_grass", self.postfilter.confident_grass),
            ("min_own_score", self.postfilter.min_own_score),
        ] {
            if !v.is_finite() {
                return Err(format!(
                    "classifier.postfilter.{key} = {v} (must be a finite number; {:e} turns the filter off)",
                    f32::MAX
                ));
            }
        }
        if let Some(n) = &self.network {
            n.validate()?;
        }
        if !(0.0..=NeighbourSpread::MAX_WEIGHT).contains(&self.spread.weight) {
            return Err(format!(
                "classifier.spread.weight = {} (must be 0..={})",
                self.spread.weight,
                NeighbourSpread::MAX_WEIGHT
            ));
        }
        let check_std = |st: &Standardizer| -> Result<usize, String> {
            let d = st.features.len();
            if d == 0 || d > MAX_DIM || st.mean.len() != d || st.inv_std.len() != d {
                return Err(format!(
                    "classifier.standardizer: {d} features with {} means and {} scales (1..={MAX_DIM}, equal)",
                    st.mean.len(),
                    st.inv_std.len()
                ));
            }
            if let Some(f) = st.features.iter().find(|&&f| f >= NUM_FEATURES) {
                return Err(format!(
                    "classifier.standardizer.features: index {f} >= {NUM_FEATURES}"
                ));
            }
            // Training lists each feature once; a repeat is a hand-edited or corrupt file
            // whose columns no longer mean what the weights were fitted to.
            if let Some((at, f)) = st
                .features
                .iter()
                .enumerate()
                .find(|&(i, f)| st.features[..i].contains(f))
            {
                return Err(format!(
                    "classifier.standardizer.features[{at}]: feature {f} is listed twice"
                ));
            }
            if st.mean.iter().chain(&st.inv_std).any(|v| !v.is_finite()) {
                return Err("classifier.standardizer has a non-finite value".to_owned());
            }
            if !self.features.coarse_patch && st.features.iter().any(|&f| f >= FIRST_PATCH_FEATURE)
            {
                return Err(format!(
                    "classifier.standardizer.features: uses coarse-patch features (index >= {FIRST_PATCH_FEATURE}) but classifier.features.coarse_patch is false"
                ));
            }
            Ok(d)
        };
        let gauss = |g: &Gaussian, d: usize, key: &str| -> Result<(), String> {
            if g.mean.len() != d || g.inv_cov.len() != d * d {
                return Err(format!(
                    "classifier.{key}: mean/inv_cov sizes do not match {d} features"
                ));
            }
            if g.mean.iter().chain(&g.inv_cov).any(|v| !v.is_finite()) || !g.log_det.is_finite() {
                return Err(format!("classifier.{key} has a non-finite value"));
            }
            Ok(())
        };
        match &self.classifier {
            Classifier::Mahalanobis(m) => gauss(&m.grass, check_std(&m.standardizer)?, "grass"),
            Classifier::GaussianRatio(m) => {
                let d = check_std(&m.standardizer)?;
                gauss(&m.grass, d, "grass")?;
                gauss(&m.other, d, "other")
            }
            Classifier::Logistic(m) => {
                let d = check_std(&m.standardizer)?;
                if m.weights.len() != d
                    || m.weights.iter().any(|w| !w.is_finite())
                    || !m.bias.is_finite()
                {
                    return Err(format!(
                        "classifier.weights: need {d} finite weights and a finite bias"
                    ));
                }
                Ok(())
            }
            Classifier::Trees(t) => {
                check_std(&t.standardizer)?;
                if !(1..=8).contains(&t.depth) {
                    return Err(format!("classifier.depth = {} (must be 1..=8)", t.depth));
                }
                let internal = (1usize << t.depth) - 1;
                let rounds = t.leaf.len() / (internal + 1);
                // No trees: every block would score the base, one verdict for the whole frame.
                if rounds == 0 {
                    return Err("classifier: the trees model holds no trees".to_owned());
                }
                if t.leaf.len() != rounds * (internal + 1)
                    || t.split_feature.len() != rounds * internal
                    || t.split_threshold.len() != rounds * internal
                {
                    return Err(
                        "classifier: tree arrays do not match depth and tree count".to_owned()
                    );
                }
                if t.split_feature.iter().any(|&f| f as usize >= NUM_FEATURES) {
                    return Err(format!("classifier.split_feature: index >= {NUM_FEATURES}"));
                }
                if !self.features.coarse_patch
                    && t.split_feature
                        .iter()
                        .any(|&f| f as usize >= FIRST_PATCH_FEATURE)
                {
                    return Err(format!(
                        "classifier.split_feature: splits on coarse-patch features (index >= {FIRST_PATCH_FEATURE}) but classifier.features.coarse_patch is false"
                    ));
                }
                if t.leaf.iter().any(|v| !v.is_finite())
                    || t.split_threshold.iter().any(|v| v.is_nan())
                    || !t.base.is_finite()
                {
                    return Err("classifier: a tree holds a non-finite value".to_owned());
                }
                // Scores are summed in f32: the largest possible one must be a finite f32, or
                // every block would score ±inf and the threshold would mean nothing.
                let bound = t.base.abs()
                    + t.leaf
                        .chunks_exact(internal + 1)
                        .map(|l| l.iter().fold(0f64, |m, v| m.max(v.abs() as f64)))
                        .sum::<f64>();
                if bound >= f32::MAX as f64 {
                    return Err(format!(
                        "classifier: base {} plus the largest leaves ({bound:e} in all) overflow a 32-bit score",
                        t.base
                    ));
                }
                Ok(())
            }
        }
    }

    /// The classifier's kind, with "+ network" when a network is averaged in.
    pub fn name(&self) -> String {
        match &self.network {
            Some(_) => format!("{} + network", self.classifier.kind()),
            None => self.classifier.kind().to_owned(),
        }
    }

    /// The decision threshold on the score.
    pub fn threshold(&self) -> f32 {
        self.operating_point.threshold
    }

    /// The published vote of a score: sigmoid(score − threshold), so vote 0.5 is the operating
    /// point and the vote grows with the score.
    #[inline]
    pub fn vote(&self, score: f32) -> f32 {
        let t = score - self.threshold();
        let v = 1.0 / (1.0 + (-t).exp());
        // Keep "vote >= 0.5 exactly when score >= threshold" through f32 rounding near 0.
        if t < 0.0 || t.is_nan() {
            v.min(0.499_999_97)
        } else {
            v.max(0.5)
        }
    }
}

/// The learned path of a `Segmenter`: features, scores and the post-filtered decision, with
/// every buffer sized at construction.
#[derive(Debug, Clone)]
pub struct LearnedPath {
    bc: BlockClassifier,
    fx: FeatureExtractor,
    features: Vec<f32>,
    /// Classifier scores before the neighbour spread.
    unspread: Vec<f32>,
    scores: Vec<f32>,
    raw: Vec<bool>,
    /// The model's network and its logit at each cell, when it has one.
    network: Option<(NetRunner, Vec<f32>)>,
    /// The model's grass envelope, when it has one, and whether it is applied.
    envelope: Option<Checker>,
    envelope_on: bool,
    /// Cells the envelope vetoed in the last frame.
    vetoed: usize,
    /// Where the last frame's time went.
    stages: LearnedStages,
}

/// Where one frame's time went on the learned path (wall time of each step, as
/// [`LearnedPath::run`] measured it): for `grassd bench vision` and `bench pipeline`, and for
/// anyone asking which part of a model a slower mower PC pays for.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LearnedStages {
    /// The block features (one fused pass over the frame, the coarse patch included).
    pub features: Duration,
    /// The classifier's scores of every cell (the trees' walk, or a linear or Gaussian model).
    pub classifier: Duration,
    /// The model's networks over the frame and their blend into the scores (exactly zero for a
    /// model without networks).
    pub networks: Duration,
    /// Neighbour spread, grass envelope, threshold, post-filter and votes.
    pub decisions: Duration,
}

impl LearnedStages {
    /// The four steps, in order, with their names (as the benchmarks print them).
    pub fn named(&self) -> [(&'static str, Duration); 4] {
        [
            ("features", self.features),
            ("classifier", self.classifier),
            ("networks", self.networks),
            ("decisions", self.decisions),
        ]
    }
}

fn vision_error(e: super::features::FeatureError) -> VisionError {
    use super::features::FeatureError as F;
    match e {
        F::ImageSize {
            want_w,
            want_h,
            got_w,
            got_h,
        } => VisionError::ImageSize {
            want_width: want_w,
            want_height: want_h,
            got_width: got_w,
            got_height: got_h,
        },
        F::Geometry {
            block,
            width,
            height,
            ..
        } => VisionError::BlockTooLarge {
            block,
            width,
            height,
        },
        F::Band(source) => VisionError::Band { source },
        other => VisionError::InvalidModel {
            reason: other.to_string(),
        },
    }
}

impl LearnedPath {
    /// # Errors
    /// [`VisionError::BlockTooLarge`] when the block does not fit, [`VisionError::InvalidModel`]
    /// for an invalid classifier.
    pub fn new(
        bc: &BlockClassifier,
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
    ) -> Result<Self, VisionError> {
        bc.validate()
            .map_err(|reason| VisionError::InvalidModel { reason })?;
        let fx = FeatureExtractor::new(width, height, block, stride, bc.features)
            .map_err(vision_error)?;
        let cells = fx.layout().cells();
        if bc.network.is_some() && (width < net::IN_SCALE || height < net::IN_SCALE) {
            return Err(VisionError::InvalidModel {
                reason: format!(
                    "classifier.network needs frames of at least {0}x{0} pixels, not {width}x{height}",
                    net::IN_SCALE
                ),
            });
        }
        let network = bc
            .network
            .as_ref()
            .map(|n| (NetRunner::new(n, Kernels::detect()), vec![0.0; cells]));
        let envelope = match &bc.envelope {
            Some(e) => Some(
                e.checker()
                    .map_err(|reason| VisionError::InvalidModel { reason })?,
            ),
            None => None,
        };
        Ok(Self {
            bc: bc.clone(),
            envelope,
            envelope_on: true,
            vetoed: 0,
            features: vec![0.0; fx.output_len()],
            unspread: vec![0.0; cells],
            scores: vec![0.0; cells],
            raw: vec![false; cells],
            network,
            fx,
            stages: LearnedStages::default(),
        })
    }

    /// Classifies one frame: `votes`/`grass` get one value per cell (post-filtered grass).
    /// Allocates nothing.
    ///
    /// # Errors
    /// [`VisionError::ImageSize`] / [`VisionError::BufferSize`] when the frame does not match.
    pub fn run(
        &mut self,
        img: RgbView<'_>,
        votes: &mut [f32],
        grass: &mut [bool],
    ) -> Result<(), VisionError> {
        let l = self.fx.layout();
        if img.data.len() != img.width * img.height * 3 {
            return Err(VisionError::BufferSize {
                width: img.width,
                height: img.height,
                want: img.width * img.height * 3,
                got: img.data.len(),
            });
        }
        let start = Instant::now();
        self.fx
            .extract(img, &mut self.features)
            .map_err(vision_error)?;
        let featured = Instant::now();
        let thr = self.bc.threshold();
        self.bc
            .classifier
            .score_all(&self.features, NUM_FEATURES, &mut self.unspread);
        let scored = Instant::now();
        let mut blended = scored;
        if let (Some((runner, logits)), Some(term)) = (&mut self.network, &self.bc.network) {
            // The frame's size was checked above and in `new`, so the network always runs.
            let ran = runner.cell_logits(
                img.data,
                (img.width, img.height),
                (l.cols, l.rows),
                (l.block, l.stride),
                logits,
            );
            debug_assert!(ran, "frame size checked at construction");
            term.blend_into(logits, &mut self.unspread);
            blended = Instant::now();
        }
        self.bc
            .spread
            .apply(l.cols, l.rows, &self.unspread, &mut self.scores);
        self.vetoed = match &self.envelope {
            Some(e) if self.envelope_on => e.veto(&self.features, NUM_FEATURES, &mut self.scores),
            _ => 0,
        };
        for (r, &s) in self.raw.iter_mut().zip(&self.scores) {
            *r = s >= thr;
        }
        self.bc
            .postfilter
            .apply(l.cols, l.rows, &self.scores, &self.raw, grass);
        for (v, &s) in votes.iter_mut().zip(&self.scores) {
            *v = self.bc.vote(s);
        }
        self.stages = LearnedStages {
            features: featured - start,
            classifier: scored - featured,
            networks: blended - scored,
            decisions: blended.elapsed(),
        };
        Ok(())
    }

    /// Where the last frame's time went (all zero before the first frame).
    pub fn stages(&self) -> LearnedStages {
        self.stages
    }

    /// Scores of the last frame (one per cell), after the neighbour spread: what the threshold
    /// decides on.
    pub fn scores(&self) -> &[f32] {
        &self.scores
    }

    /// How many cells of the last frame the grass envelope vetoed.
    pub fn vetoed(&self) -> usize {
        self.vetoed
    }

    /// Whether the model's grass envelope checks the cells (it has one, and it is on).
    pub fn has_envelope(&self) -> bool {
        self.envelope.is_some() && self.envelope_on
    }

    /// Turns the grass envelope off (`false`) or back on for the following frames: for a
    /// check of what the classifier alone decides.
    pub fn set_envelope_on(&mut self, on: bool) {
        self.envelope_on = on;
    }

    /// Features of the last frame (cells x [`NUM_FEATURES`]).
    pub fn features(&self) -> &[f32] {
        &self.features
    }

    pub fn classifier(&self) -> &BlockClassifier {
        &self.bc
    }

    /// Extracts the features of every following frame in bands on `pool` (see
    /// [`FeatureExtractor::set_bands`]).
    pub fn set_bands(&mut self, pool: std::sync::Arc<super::bands::BandPool>) {
        self.fx.set_bands(pool);
    }
}

/// Labelled blocks gathered frame by frame for training / calibration, with each frame's
/// whole grid kept so scores can be spread over neighbours as the pipeline does.
#[derive(Clone, Debug, Default)]
pub struct BlockSet {
    /// Row-major [`NUM_FEATURES`]-wide rows of the labelled cells.
    pub x: Vec<f32>,
    pub grass: Vec<bool>,
    grids: Vec<FrameGrid>,
}

/// One frame's features of every cell and which cells are labelled (in `BlockSet` order).
#[derive(Clone, Debug)]
struct FrameGrid {
    cols: usize,
    rows: usize,
    features: Vec<f32>,
    labelled: Vec<usize>,
    /// The frame's network input and target, for a classifier with a network.
    net: Option<NetFrame>,
}

/// What the network needs of one frame: its input and dense target (to train it), its tile
/// means (to score it as the pipeline does, [`NetRunner::forward_tiles`]), and where its
/// cells are.
#[derive(Clone, Debug)]
pub struct NetFrame {
    pub example: Example,
    pub tiles: net::TileMeans,
    pub block: usize,
    pub stride: usize,
}

impl BlockSet {
    /// Adds the labelled cells of one `cols`x`rows` frame grid (`labels[i]` = None for
    /// skipped cells); `features` holds every cell's row. Cells beyond the grid or beyond
    /// `features` are ignored, so the grid and the kept cells always agree.
    pub fn add_frame(
        &mut self,
        features: &[f32],
        cols: usize,
        rows: usize,
        labels: impl IntoIterator<Item = Option<bool>>,
    ) {
        let (cols, rows) = if cols * rows * NUM_FEATURES <= features.len() {
            (cols, rows)
        } else {
            // Fewer rows than the caller said: keep the whole rows there are.
            let cells = features.len() / NUM_FEATURES;
            (cols, cells.checked_div(cols).unwrap_or(0))
        };
        let cells = cols * rows;
        let mut labelled = Vec::new();
        for (i, l) in labels.into_iter().enumerate().take(cells) {
            if let Some(g) = l {
                self.x
                    .extend_from_slice(&features[i * NUM_FEATURES..(i + 1) * NUM_FEATURES]);
                self.grass.push(g);
                labelled.push(i);
            }
        }
        self.grids.push(FrameGrid {
            cols,
            rows,
            features: features[..cells * NUM_FEATURES].to_vec(),
            labelled,
            net: None,
        });
    }

    /// Gives the frame added last its network input (see [`NetFrame`]).
    pub fn set_network_input(&mut self, frame: NetFrame) {
        if let Some(g) = self.grids.last_mut() {
            g.net = Some(frame);
        }
    }

    /// Whether every frame has its network input.
    pub fn has_network_inputs(&self) -> bool {
        self.grids.iter().all(|g| g.net.is_some())
    }

    /// The network examples of every frame that has one.
    pub fn network_examples(&self) -> impl Iterator<Item = &Example> {
        self.grids
            .iter()
            .filter_map(|g| g.net.as_ref().map(|n| &n.example))
    }

    /// Appends every frame of `other`.
    pub fn extend(&mut self, other: &BlockSet) {
        self.x.extend_from_slice(&other.x);
        self.grass.extend_from_slice(&other.grass);
        self.grids.extend(other.grids.iter().cloned());
    }

    /// Scores of the labelled cells (in `grass` order) as the pipeline computes them: every
    /// cell of each frame scored (averaged with `network`'s logits if given), then spread over
    /// its neighbours, then `-inf` where outside the `envelope`.
    ///
    /// # Panics
    /// With a `network`, when a frame lacks its network input ([`Self::set_network_input`]):
    /// the caller gathered the set for a classifier without one.
    pub fn scores(
        &self,
        classifier: &Classifier,
        network: Option<&NetworkTerm>,
        spread: NeighbourSpread,
        envelope: Option<&Checker>,
    ) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.len());
        let mut runner = network.map(|n| NetRunner::new(n, Kernels::detect()));
        for g in &self.grids {
            let cells = g.cols * g.rows;
            let mut raw = vec![0f32; cells];
            classifier.score_all(&g.features, NUM_FEATURES, &mut raw);
            if let (Some(r), Some(term)) = (&mut runner, network) {
                let nf = g
                    .net
                    .as_ref()
                    .expect("a block set scored with a network holds every frame's input");
                let mut logits = vec![0f32; cells];
                let map = r.forward_tiles(&nf.tiles);
                net::cell_logits(
                    map,
                    &nf.tiles.map,
                    (g.cols, g.rows),
                    (nf.block, nf.stride),
                    &mut logits,
                );
                term.blend_into(&logits, &mut raw);
            }
            let mut spread_scores = vec![0f32; cells];
            spread.apply(g.cols, g.rows, &raw, &mut spread_scores);
            if let Some(e) = envelope {
                e.veto(&g.features, NUM_FEATURES, &mut spread_scores);
            }
            out.extend(g.labelled.iter().map(|&i| spread_scores[i]));
        }
        out
    }

    /// The feature rows of the grass blocks.
    pub fn grass_rows(&self) -> impl Iterator<Item = &[f32]> {
        self.x
            .chunks_exact(NUM_FEATURES)
            .zip(&self.grass)
            .filter(|(_, &g)| g)
            .map(|(row, _)| row)
    }

    pub fn samples(&self) -> Result<Samples<'_>, ClassifierError> {
        Samples::new(&self.x, NUM_FEATURES, &self.grass)
    }

    pub fn len(&self) -> usize {
        self.grass.len()
    }

    pub fn is_empty(&self) -> bool {
        self.grass.is_empty()
    }
}

/// Why a learned classifier could not be built.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("training")]
    Train(#[from] ClassifierError),
    #[error("choosing the operating point on the validation blocks")]
    OperatingPoint(#[from] OperatingPointError),
    #[error("training the network: a frame lacks its network input, or a fold's training frames are empty")]
    NetworkInput,
}

/// Folds of [`learn_kfold`].
pub const KFOLD: usize = 3;

/// The group a frame's fold is drawn by ([`fold_of`]): its name's prefix and its trailing
/// number's block of 20 (`iid000041` to `iid000059` together: neighbours of one recording
/// stretch, near-duplicates), or, for a number of 12 digits or more (the milliseconds of
/// `grassd snapshot`'s `<camera>-<ms>` folders), its minute. Neighbours across a block's edge
/// (`iid000099`, `iid000103`) fall in different groups. `None` for a name without a number.
pub fn fold_group(name: &str) -> Option<String> {
    let digits = name.bytes().rev().take_while(u8::is_ascii_digit).count();
    let n: u64 = name[name.len() - digits..].parse().ok()?;
    let bucket = if n >= 1_000_000_000_000 {
        n / 60_000
    } else {
        n / 20
    };
    Some(format!("{}#{bucket}", &name[..name.len() - digits]))
}

/// The fold of a frame for [`learn_kfold`]: frames of one [`fold_group`] share a fold, so
/// out-of-fold scores are not flattered by a neighbour in the training folds; names without
/// a number hash alone.
pub fn fold_of(name: &str, k: usize) -> usize {
    let key = fold_group(name).unwrap_or_else(|| name.to_owned());
    ((crate::fnv1a64(key.bytes()) >> 7) % k.max(1) as u64) as usize
}

/// Folds for frames named `names`, and whether they are grouped: [`fold_of`] (neighbouring
/// numbers together) when that fills every fold, else one hash per name (a small dataset
/// numbered 0, 1, 2, … would otherwise land in a single fold).
pub fn assign_folds(names: &[&str], k: usize) -> (Vec<usize>, bool) {
    let grouped: Vec<usize> = names.iter().map(|n| fold_of(n, k)).collect();
    let used = (0..k).filter(|f| grouped.contains(f)).count();
    if used == k.min(names.len()) {
        return (grouped, true);
    }
    (
        names.iter().map(|n| fold_of(&format!("{n}#"), k)).collect(),
        false,
    )
}

/// How [`learn_kfold`] trains the network averaged into a classifier's scores.
#[derive(Clone, Copy, Debug)]
pub struct NetworkPlan {
    pub train: net::TrainParams,
    /// Weight of the network's logit in the score (see [`NetworkTerm`]).
    pub blend: f32,
    /// Networks per term (an ensemble when above 1): member `i` from seed `train.seed + i`.
    pub members: usize,
}

/// Trains `kind` on all `frames` (each with its fold), choosing the threshold for `target`
/// grass recall on out-of-fold scores: for each fold a model trained on the other folds scores
/// it, the threshold is picked on all those scores, and the final model (trained on every
/// frame) gets that threshold. Uses every labelled frame for training and picks the threshold
/// on as many frames as there are, instead of spending a third of the data on validation
/// only (in the study: obstacle recall 0.64 -> 0.71 on the held-out test frames, with the test
/// grass recall closer to the target). Falls back to the training scores when a fold lacks a
/// class.
///
/// With a `network` plan, a network term is trained the same way (one per fold and one on
/// every frame; each of its `members` networks, member `i` from seed `(seed + i) * 100 +
/// job`, on its own thread while the classifier trains), and the out-of-fold scores average
/// each fold's classifier with that fold's term, mixed .632 / .368 with the same classifier
/// averaged with the final term ([`point632_scores`]: the fold terms alone understate the
/// final one on new frames). The frames then need their network inputs ([`BlockSet::set_network_input`]).
///
/// # Errors
/// [`LearnError`] when a class is missing, a frame lacks its network input, or the operating
/// point cannot be chosen.
#[allow(clippy::too_many_arguments)]
pub fn learn_kfold(
    kind: ClassifierKind,
    features: FeatureConfig,
    feature_set: &[usize],
    frames: &[(usize, BlockSet)],
    k: usize,
    target: f64,
    chosen_on: &str,
    network: Option<NetworkPlan>,
) -> Result<BlockClassifier, LearnError> {
    let merge = |sel: &dyn Fn(usize) -> bool| {
        let mut b = BlockSet::default();
        for (f, set) in frames {
            if sel(*f) {
                b.extend(set);
            }
        }
        b
    };
    if network.is_some() && !frames.iter().all(|(_, s)| s.has_network_inputs()) {
        return Err(LearnError::NetworkInput);
    }
    let spread = kind.default_spread();
    let feats = feature_set.to_vec();
    // Network jobs 0..k leave fold j out; job k sees every frame.
    let train_net = |job: usize, member: usize, plan: NetworkPlan| -> Option<net::Net> {
        let examples: Vec<&Example> = frames
            .iter()
            .filter(|(f, _)| job == k || *f != job)
            .flat_map(|(_, s)| s.network_examples())
            .collect();
        if examples.is_empty() {
            return None;
        }
        let seed = (plan.train.seed + member as u64) * 100 + job as u64;
        let mut t = net::Trainer::new(net::Net::init(seed));
        t.train(&examples, &net::TrainParams { seed, ..plan.train });
        Some(t.net)
    };
    std::thread::scope(|scope| {
        // jobs[job][member]
        let jobs: Vec<Vec<_>> = match network {
            Some(plan) => (0..=k)
                .map(|job| {
                    (0..plan.members.max(1))
                        .map(|member| scope.spawn(move || train_net(job, member, plan)))
                        .collect()
                })
                .collect(),
            None => Vec::new(),
        };
        let mut fold_classifiers = Vec::with_capacity(k);
        for fold in 0..k {
            let tr = merge(&|f| f != fold);
            let va = merge(&|f| f == fold);
            let both = |b: &BlockSet| b.grass.contains(&true) && b.grass.contains(&false);
            if va.is_empty() || !both(&tr) {
                fold_classifiers.push(None);
                continue;
            }
            let envelope = fitted_checker(&tr);
            fold_classifiers.push(Some((kind.train(&tr.samples()?, &feats)?, va, envelope)));
        }
        let all = merge(&|_| true);
        let classifier = kind.train(&all.samples()?, &feats)?;
        let mut nets: Vec<Option<NetworkTerm>> = Vec::with_capacity(jobs.len());
        for members in jobs {
            // A panic in a training thread is a bug; carry it to the caller's thread.
            let trained: Option<Vec<net::Net>> = members
                .into_iter()
                .map(|m| m.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect();
            // Jobs exist only with a plan.
            let blend = network.map_or(0.0, |p| p.blend);
            nets.push(trained.map(|nets| NetworkTerm { blend, nets }));
        }
        if network.is_some() && nets.iter().any(Option::is_none) {
            return Err(LearnError::NetworkInput);
        }
        let final_net = nets.pop().flatten();
        let (mut oof_s, mut oof_y) = (Vec::new(), Vec::new());
        let mut mixed = false;
        for (fold, fc) in fold_classifiers.into_iter().enumerate() {
            if let Some((c, va, envelope)) = fc {
                let n = nets.get(fold).and_then(Option::as_ref);
                let held_out = va.scores(&c, n, spread, envelope.as_ref());
                match (n, &final_net) {
                    (Some(_), Some(f)) => {
                        let seen = va.scores(&c, Some(f), spread, envelope.as_ref());
                        oof_s.extend(point632_scores(&held_out, &seen));
                        mixed = true;
                    }
                    _ => oof_s.extend(held_out),
                }
                oof_y.extend(va.grass);
            }
        }
        let envelope = GrassEnvelope::fit(&all);
        let mut chosen_on = chosen_on.to_owned();
        if !(oof_y.contains(&true) && oof_y.contains(&false)) {
            oof_s = all.scores(
                &classifier,
                final_net.as_ref(),
                spread,
                fitted_checker(&all).as_ref(),
            );
            oof_y = all.grass.clone();
            chosen_on += " (folds lacked a class: training scores)";
        } else if mixed {
            chosen_on += "; each block's network term .632 from its fold's networks, .368 from the final ones";
        }
        let operating_point = super::operating_point::choose(&oof_s, &oof_y, target, &chosen_on)?;
        let postfilter = PostFilter::from_validation(&oof_s, &oof_y);
        Ok(BlockClassifier {
            features,
            feature_layout: super::features::layout_signature(),
            classifier,
            spread,
            operating_point,
            postfilter,
            network: final_net,
            envelope,
        })
    })
}

/// Efron's .632 weight of the estimate from data the model did not see (Efron & Tibshirani,
/// "Improvements on cross-validation: the .632+ bootstrap method", JASA 1997); the rest goes to
/// the estimate from data it learned from.
pub const HELD_OUT_WEIGHT: f32 = 0.632;

/// The out-of-fold scores a network blend's threshold is chosen on: per block,
/// [`HELD_OUT_WEIGHT`] of its score with its fold's networks (`held_out`: they never saw its
/// frame) and the rest of its score with the final networks (`seen`: trained on every frame,
/// its own included), the trees being the fold's in both.
///
/// Why: the fold networks learn from two thirds of the frames, and a network needs more frames
/// than trees do, so on frames nobody trained on the final networks score grass higher than the
/// fold networks scored their held-out frames. A threshold chosen on the fold networks' scores
/// alone then lets through more obstacles than the target means on every new frame (on the
/// accuracy study's 26 test frames: 97.8 % grass recall for a 95 % target), and one chosen with
/// the final networks on their own frames errs as far the other way (91.2 %). The two are a
/// pessimistic and an optimistic estimate of the same thing, which Efron's .632 estimator
/// weighs; the weights are his, not fitted here. A block `-inf` in either (vetoed by the
/// envelope, or a non-finite logit) stays `-inf`: scores are never `+inf`.
pub fn point632_scores(held_out: &[f32], seen: &[f32]) -> Vec<f32> {
    debug_assert_eq!(held_out.len(), seen.len(), "the same blocks scored twice");
    held_out
        .iter()
        .zip(seen)
        .map(|(&h, &s)| HELD_OUT_WEIGHT * h + (1.0 - HELD_OUT_WEIGHT) * s)
        .collect()
}

/// The checker of the envelope fitted on `set`'s grass (none without grass).
fn fitted_checker(set: &BlockSet) -> Option<Checker> {
    GrassEnvelope::fit(set).map(|e| e.checker().expect("a fitted envelope resolves"))
}

/// Trains `kind` on `train`, chooses its threshold on `validation` for `target` grass recall,
/// and derives the post-filter levels from the validation obstacle scores.
///
/// # Errors
/// [`LearnError`] when a class is missing or the operating point cannot be chosen.
pub fn learn(
    kind: ClassifierKind,
    features: FeatureConfig,
    train: &BlockSet,
    validation: &BlockSet,
    target: f64,
    chosen_on: &str,
) -> Result<BlockClassifier, LearnError> {
    let classifier = kind.train(&train.samples()?, &kind.default_features())?;
    let spread = kind.default_spread();
    let envelope = GrassEnvelope::fit(train);
    let checker = envelope
        .as_ref()
        .map(|e| e.checker().expect("a fitted envelope resolves"));
    let scores = validation.scores(&classifier, None, spread, checker.as_ref());
    let operating_point =
        super::operating_point::choose(&scores, &validation.grass, target, chosen_on)?;
    let postfilter = PostFilter::from_validation(&scores, &validation.grass);
    Ok(BlockClassifier {
        features,
        feature_layout: super::features::layout_signature(),
        classifier,
        spread,
        operating_point,
        postfilter,
        network: None,
        envelope,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ident_standardizer(d: usize) -> Standardizer {
        Standardizer {
            features: (0..d).collect(),
            mean: vec![0.0; d],
            inv_std: vec![1.0; d],
        }
    }

    #[test]
    fn the_632_scores_weigh_the_held_out_score_632_and_keep_a_vetoed_block_vetoed() {
        let held_out = [0.0, f32::NEG_INFINITY, 2.0, -1.0];
        let seen = [1.0, f32::NEG_INFINITY, 4.0, 1.0];
        let got = point632_scores(&held_out, &seen);
        // Hand-computed: 0.632 h + 0.368 s.
        let want = [0.368, f32::NEG_INFINITY, 2.736, -0.264];
        for (g, w) in got.iter().zip(want) {
            assert!(g == &w || (g - w).abs() < 1e-6, "{got:?} against {want:?}");
        }
        // A fold network that failed on a block (a NaN logit is -inf after the blend) keeps
        // it an obstacle whatever the final networks say.
        assert_eq!(
            point632_scores(&[f32::NEG_INFINITY], &[3.0]),
            [f32::NEG_INFINITY]
        );
    }

    #[test]
    fn training_scores_spread_like_the_pipeline_on_a_real_photo() {
        // The threshold is chosen on `BlockSet::scores`; the pipeline decides on
        // `LearnedPath::scores`: they must be the same numbers.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let img = crate::frame::load_rgb(&root.join("fixtures/replay/weed00.jpg")).unwrap();
        let m = super::super::Model::load(&root.join("fixtures/models/trees.json")).unwrap();
        let bc = m.classifier.clone().unwrap();
        assert!(
            bc.spread.weight > 0.0,
            "the shipped trees spread their scores"
        );
        let mut lp = LearnedPath::new(&bc, img.width, img.height, m.block, m.stride).unwrap();
        let cells = lp.fx.layout().cells();
        let cols = lp.fx.layout().cols;
        let (mut votes, mut grass) = (vec![0f32; cells], vec![false; cells]);
        lp.run(img.view(), &mut votes, &mut grass).unwrap();
        // Every third cell labelled, alternating classes.
        let labels: Vec<Option<bool>> = (0..cells)
            .map(|i| (i % 3 == 0).then_some(i % 2 == 0))
            .collect();
        let mut set = BlockSet::default();
        let rows = lp.fx.layout().rows;
        set.add_frame(lp.features(), cols, rows, labels.iter().copied());
        let checker = bc.envelope.as_ref().map(|e| e.checker().unwrap());
        assert!(
            checker.is_some(),
            "the shipped default has a grass envelope"
        );
        let from_set = set.scores(
            &bc.classifier,
            bc.network.as_ref(),
            bc.spread,
            checker.as_ref(),
        );
        let from_path: Vec<f32> = (0..cells)
            .filter(|i| labels[*i].is_some())
            .map(|i| lp.scores()[i])
            .collect();
        assert_eq!(from_set, from_path);
        // And the spread really moved something (the photo has obstacle-looking cells).
        let mut raw = vec![0f32; cells];
        bc.classifier
            .score_all(lp.features(), NUM_FEATURES, &mut raw);
        assert!(raw.iter().zip(lp.scores()).any(|(r, s)| s < r));
        assert!(raw.iter().zip(lp.scores()).all(|(r, s)| s <= r));
    }

    #[test]
    fn a_network_is_averaged_into_the_scores_before_the_spread_in_the_pipeline_and_in_training() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let img = crate::frame::load_rgb(&root.join("fixtures/replay/weed00.jpg")).unwrap();
        let m = super::super::Model::load(&root.join("fixtures/models/default.json")).unwrap();
        let mut bc = m.classifier.clone().unwrap();
        // Scores by hand below are the network's and the spread's only (the envelope's veto
        // has its own tests).
        bc.envelope = None;
        // A trained-looking network: initialised, then moved off batch norm's identity.
        let mut n = net::Net::init(5);
        for (i, v) in n.running_mean.iter_mut().enumerate() {
            *v = (i % 7) as f32 * 0.1 - 0.3;
        }
        let term = NetworkTerm::single(0.3, n);
        bc.network = Some(term.clone());
        bc.validate().unwrap();
        let mut lp = LearnedPath::new(&bc, img.width, img.height, m.block, m.stride).unwrap();
        let l = lp.fx.layout();
        let cells = l.cells();
        let (mut votes, mut grass) = (vec![0f32; cells], vec![false; cells]);
        lp.run(img.view(), &mut votes, &mut grass).unwrap();

        // By hand, from the reference network: (1 - b) * trees + b * logit, then the spread.
        let input = net::net_input(&img.data, img.width, img.height).unwrap();
        let map = term.forward(&input);
        let mut want = vec![0f32; cells];
        bc.classifier
            .score_all(lp.features(), NUM_FEATURES, &mut want);
        let mut trees_only = vec![0f32; cells];
        bc.spread.apply(l.cols, l.rows, &want, &mut trees_only);
        for (i, w) in want.iter_mut().enumerate() {
            let (r, c) = (i / l.cols, i % l.cols);
            let z = net::sample_at(
                &map,
                &input,
                c * l.stride + l.block / 2,
                r * l.stride + l.block / 2,
            );
            *w = 0.7 * *w + 0.3 * z;
        }
        let mut spread = vec![0f32; cells];
        bc.spread.apply(l.cols, l.rows, &want, &mut spread);
        for (g, w) in lp.scores().iter().zip(&spread) {
            assert!((g - w).abs() <= 1e-4 * w.abs().max(1.0), "{g} vs {w}");
        }
        assert!(
            lp.scores()
                .iter()
                .zip(&trees_only)
                .any(|(a, b)| (a - b).abs() > 0.01),
            "the network changed no score"
        );

        // Training scores the same frame with the same network to the same bits.
        let labels: Vec<Option<bool>> = (0..cells).map(|i| Some(i % 2 == 0)).collect();
        let mut set = BlockSet::default();
        set.add_frame(lp.features(), l.cols, l.rows, labels.iter().copied());
        assert!(!set.has_network_inputs());
        set.set_network_input(NetFrame {
            example: Example {
                target: net::Target::from_mask(
                    &vec![255; img.width * img.height],
                    img.width,
                    img.height,
                ),
                input,
            },
            tiles: {
                let mut t = net::TileMeans::default();
                assert!(t.compute(&img.data, img.width, img.height));
                t
            },
            block: l.block,
            stride: l.stride,
        });
        assert!(set.has_network_inputs());
        assert_eq!(
            set.scores(&bc.classifier, bc.network.as_ref(), bc.spread, None),
            lp.scores()
        );

        // The model file keeps it; a bad one names its key.
        let json = serde_json::to_string(&bc).unwrap();
        let back: BlockClassifier = serde_json::from_str(&json).unwrap();
        assert_eq!(back, bc);
        let mut bad = bc.clone();
        bad.network.as_mut().unwrap().blend = 0.0;
        assert!(bad
            .validate()
            .unwrap_err()
            .contains("classifier.network.blend"));
        let mut bad = bc.clone();
        bad.network.as_mut().unwrap().nets[0].params.pop();
        let e = bad.validate().unwrap_err();
        assert!(
            e.contains("classifier.network.net.params has 5920 values"),
            "{e}"
        );
        let mut bad = bc;
        bad.network.as_mut().unwrap().nets[0].running_var[3] = f32::NAN;
        let e = bad.validate().unwrap_err();
        assert!(e.contains("classifier.network.net.running_var[3]"), "{e}");
    }

    #[test]
    fn the_shipped_models_score_a_real_photo_the_same_in_vector_lanes_and_row_by_row() {
        // The shipped trees (depth 6, 150 rounds, 157-wide rows) on real features: the vector
        // walks (AVX-512 and AVX2, where this CPU has them; and AVX2 alone) must give every
        // block exactly the scalar score.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let img = crate::frame::load_rgb(&root.join("fixtures/replay/weed00.jpg")).unwrap();
        for name in ["default.json", "trees.json", "mower-no-row.json"] {
            let m = super::super::Model::load(&root.join("fixtures/models").join(name)).unwrap();
            let bc = m.classifier.clone().unwrap();
            let Classifier::Trees(trees) = &bc.classifier else {
                panic!("{name}: the shipped model is trees");
            };
            assert_eq!(bc.network.is_some(), name == "default.json", "{name}");
            let mut lp = LearnedPath::new(&bc, img.width, img.height, m.block, m.stride).unwrap();
            let cells = lp.fx.layout().cells();
            let (mut votes, mut grass) = (vec![0f32; cells], vec![false; cells]);
            assert_eq!(
                lp.stages(),
                LearnedStages::default(),
                "{name}: before a frame"
            );
            lp.run(img.view(), &mut votes, &mut grass).unwrap();
            // The frame's time by step: the networks' only where the model has them.
            let st = lp.stages();
            assert!(
                st.features > Duration::ZERO && st.classifier > Duration::ZERO,
                "{st:?}"
            );
            assert_eq!(
                st.networks > Duration::ZERO,
                bc.network.is_some(),
                "{name}: {st:?}"
            );
            let mut lanes = vec![f32::NAN; cells];
            let done = super::super::fast_trees::score_rows(
                trees,
                lp.features(),
                NUM_FEATURES,
                &mut lanes,
            );
            if super::super::fast_trees::available() {
                assert_eq!(done, cells / 8 * 8, "{name}");
            }
            let mut avx2_lanes = vec![f32::NAN; cells];
            let avx2_done = super::super::fast_trees::score_rows_with(
                trees,
                lp.features(),
                NUM_FEATURES,
                &mut avx2_lanes,
                false,
            );
            assert_eq!(avx2_done, done, "{name}");
            let mut all = vec![f32::NAN; cells];
            trees.score_rows(lp.features(), NUM_FEATURES, &mut all);
            for (i, row) in lp.features().chunks_exact(NUM_FEATURES).enumerate() {
                let want = trees.score(row);
                assert_eq!(all[i].to_bits(), want.to_bits(), "{name}: block {i}");
                if i < done {
                    assert_eq!(lanes[i].to_bits(), want.to_bits(), "{name}: lane block {i}");
                    assert_eq!(
                        avx2_lanes[i].to_bits(),
                        want.to_bits(),
                        "{name}: AVX2 block {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_block_set_frame_with_fewer_features_than_its_grid_keeps_whole_rows_and_scores() {
        let mut set = BlockSet::default();
        // Said 3x3, but features for 2 rows only; labels for all 9 cells.
        let features: Vec<f32> = (0..6 * NUM_FEATURES).map(|v| v as f32).collect();
        set.add_frame(&features, 3, 3, (0..9).map(|i| Some(i % 2 == 0)));
        assert_eq!(set.len(), 6);
        let clf = Classifier::Logistic(Logistic {
            standardizer: ident_standardizer(1),
            weights: vec![1.0],
            bias: 0.0,
            l2: 0.0,
        });
        let s = set.scores(&clf, None, NeighbourSpread { weight: 1.0 }, None);
        assert_eq!(s.len(), 6);
        set.add_frame(&features, 0, 3, (0..9).map(|_| Some(true)));
        assert_eq!(set.len(), 6);
    }

    #[test]
    fn a_model_without_spread_loads_with_it_off_and_a_bad_weight_names_the_key() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("fixtures/models/default.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let c = v["classifier"].as_object_mut().unwrap();
        c.remove("spread");
        let bc: BlockClassifier = serde_json::from_value(v["classifier"].clone()).unwrap();
        assert_eq!(bc.spread, NeighbourSpread::default());
        assert_eq!(bc.spread.weight, 0.0);
        let mut bad = bc.clone();
        bad.spread.weight = 9.0;
        let err = bad.validate().unwrap_err();
        assert!(err.contains("classifier.spread.weight"), "{err}");
        bad.spread.weight = f32::NAN;
        assert!(bad.validate().is_err());
    }

    #[test]
    fn a_model_without_coarse_patch_loads_with_it_off_and_cannot_split_on_the_patch() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("fixtures/models/default.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["classifier"]["features"]
            .as_object_mut()
            .unwrap()
            .remove("coarse_patch");
        let mut bc: BlockClassifier = serde_json::from_value(v["classifier"].clone()).unwrap();
        assert!(!bc.features.coarse_patch);
        let Classifier::Trees(t) = &mut bc.classifier else {
            panic!("the default is trees")
        };
        // Whatever the shipped trees split on, make them own-block only: valid without the patch.
        t.split_feature
            .iter_mut()
            .for_each(|f| *f %= FIRST_CONTEXT_FEATURE as u16);
        t.standardizer
            .features
            .retain(|&f| f < FIRST_CONTEXT_FEATURE);
        t.standardizer.mean.truncate(t.standardizer.features.len());
        t.standardizer
            .inv_std
            .truncate(t.standardizer.features.len());
        bc.validate().unwrap();
        let Classifier::Trees(t) = &mut bc.classifier else {
            unreachable!()
        };
        t.split_feature[0] = FIRST_PATCH_FEATURE as u16 + 5;
        let err = bc.validate().unwrap_err();
        assert!(err.contains("classifier.features.coarse_patch"), "{err}");
        bc.features.coarse_patch = true;
        bc.validate().unwrap();
    }

    #[test]
    fn a_feature_listed_twice_in_the_standardizer_is_refused_at_its_index() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("fixtures/models/default.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut bc: BlockClassifier = serde_json::from_value(v["classifier"].clone()).unwrap();
        bc.validate().unwrap();
        let Classifier::Trees(t) = &mut bc.classifier else {
            panic!("the default is trees")
        };
        let first = t.standardizer.features[0];
        t.standardizer.features[3] = first;
        let err = bc.validate().unwrap_err();
        assert!(
            err.contains(&format!(
                "classifier.standardizer.features[3]: feature {first} is listed twice"
            )),
            "{err}"
        );
    }

    #[test]
    fn mahalanobis_distance_of_a_known_vector_under_a_known_covariance_is_hand_computed() {
        // Σ = [[4, 2], [2, 3]], det = 8, Σ⁻¹ = [[3, -2], [-2, 4]] / 8.
        // x − μ = (1, 2): d² = (3·1 − 2·2·1·2 + 4·4) / 8 = (3 − 8 + 16) / 8 = 11/8.
        let cov = DMatrix::from_row_slice(2, 2, &[4.0, 2.0, 2.0, 3.0]);
        let g = Gaussian::from_mean_cov(vec![1.0, -1.0], &cov, "test").unwrap();
        let d2 = g.mahalanobis2(&[2.0, 1.0]);
        assert!((d2 - 11.0 / 8.0).abs() < 1e-12, "{d2}");
        assert!((g.log_det - 8f64.ln()).abs() < 1e-12);
        let m = Mahalanobis {
            standardizer: ident_standardizer(2),
            grass: g,
        };
        assert!((m.score(&[2.0, 1.0]) + 11.0 / 8.0).abs() < 1e-6);
    }

    #[test]
    fn the_likelihood_ratio_of_two_known_gaussians_is_hand_computed() {
        // grass N(0, I), other N((2,0), 4I): at x = (1, 0)
        // log N_g = −½(1 + 0), log N_o = −½(1/4 + ln 16); ratio = −½ + ⅛ + ½ ln 16.
        let grass = Gaussian::from_mean_cov(vec![0.0, 0.0], &DMatrix::identity(2, 2), "t").unwrap();
        let other =
            Gaussian::from_mean_cov(vec![2.0, 0.0], &(DMatrix::identity(2, 2) * 4.0), "t").unwrap();
        let m = GaussianRatio {
            standardizer: ident_standardizer(2),
            grass,
            other,
        };
        let want = -0.5 + 0.125 + 0.5 * 16f64.ln();
        assert!((m.score(&[1.0, 0.0]) as f64 - want).abs() < 1e-6);
    }

    #[test]
    fn a_logistic_models_score_is_bias_plus_weights_dot_standardised_features() {
        // features [2, 0] of a 3-wide row; z = ((x − mean) · inv_std).
        let m = Logistic {
            standardizer: Standardizer {
                features: vec![2, 0],
                mean: vec![1.0, 0.5],
                inv_std: vec![0.5, 2.0],
            },
            weights: vec![1.5, -2.0],
            bias: 0.25,
            l2: 0.0,
        };
        // row = [1.0, 9.0, 5.0]: z = ((5−1)·0.5, (1−0.5)·2) = (2, 1); score = 0.25 + 3 − 2.
        assert!((m.score(&[1.0, 9.0, 5.0]) - 1.25).abs() < 1e-6);
    }

    #[test]
    fn logistic_training_recovers_the_sign_and_separates_a_separable_toy_set() {
        // grass when x0 > 0, x1 is noise.
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..200 {
            let a = (i as f32 - 100.0) / 50.0;
            let b = ((i * 37) % 11) as f32 / 11.0;
            x.extend_from_slice(&[a, b]);
            y.push(a > 0.0);
        }
        let s = Samples::new(&x, 2, &y).unwrap();
        let m = Logistic::train(&s, &[0, 1], 1.0, true).unwrap();
        assert!(m.weights[0] > 1.0 && m.weights[0].abs() > 5.0 * m.weights[1].abs());
        let correct = (0..s.len())
            .filter(|&i| (m.score(s.row(i)) > 0.0) == y[i])
            .count();
        assert!(correct >= 196, "{correct}");
    }

    #[test]
    fn gaussian_fits_recover_a_known_mean_and_covariance() {
        // Four points (±1, ±1) around (3, 5): sample covariance (n−1) = 4/3 I.
        let x = [4.0, 6.0, 2.0, 6.0, 4.0, 4.0, 2.0, 4.0, 3.0, 5.0, 3.0, 5.0];
        let y = [true, true, true, true, false, false];
        let s = Samples::new(&x, 2, &y).unwrap();
        let st = ident_standardizer(2);
        let g = Gaussian::fit(&s, &st, true, 0.0, "t").unwrap();
        assert_eq!(g.mean, vec![3.0, 5.0]);
        assert!((g.inv_cov[0] - 0.75).abs() < 1e-12 && g.inv_cov[1].abs() < 1e-12);
    }

    /// Fixed small trees for the 400-sample toy set, so the test does not move with the
    /// default parameters.
    const XOR_PARAMS: TreeParams = TreeParams {
        rounds: 30,
        depth: 3,
        learning_rate: 0.2,
        lambda: 1.0,
        min_child_hessian: 5.0,
    };

    #[test]
    fn boosted_trees_learn_an_xor_that_no_linear_model_can() {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..400 {
            let a = ((i * 7919) % 400) as f32 / 200.0 - 1.0;
            let b = ((i * 104_729) % 397) as f32 / 198.5 - 1.0;
            x.extend_from_slice(&[a, b]);
            y.push((a > 0.0) != (b > 0.0));
        }
        let s = Samples::new(&x, 2, &y).unwrap();
        let t = Trees::train(&s, &[0, 1], XOR_PARAMS).unwrap();
        let correct = (0..s.len())
            .filter(|&i| (t.score(s.row(i)) > 0.0) == y[i])
            .count();
        assert!(correct >= 390, "{correct}");
        // Trained twice: identical (deterministic).
        let t2 = Trees::train(&s, &[0, 1], XOR_PARAMS).unwrap();
        assert_eq!(t, t2);
    }

    #[test]
    fn classifiers_round_trip_through_json() {
        let m = Classifier::Logistic(Logistic {
            standardizer: ident_standardizer(1),
            weights: vec![0.5],
            bias: -1.0,
            l2: 1.0,
        });
        let s = serde_json::to_string(&m).unwrap();
        assert!(s.contains("\"kind\":\"logistic\""));
        let back: Classifier = serde_json::from_str(&s).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn neighbouring_frame_numbers_share_a_fold_and_folds_cover_every_index() {
        assert_eq!(fold_of("iid000041", 3), fold_of("iid000059", 3));
        let folds: std::collections::HashSet<usize> = (0..40)
            .map(|i| fold_of(&format!("f{:04}", i * 20), 3))
            .collect();
        assert_eq!(folds.len(), 3);
        assert!(fold_of("no-digits", 3) < 3);
        // Twenty frames numbered 0..19 would share one fold; assign_folds spreads them.
        let names: Vec<String> = (0..20).map(|i| format!("frame{i:03}")).collect();
        let refs: Vec<&str> = names.iter().map(|n| n.as_str()).collect();
        let (f, grouped) = assign_folds(&refs, 3);
        assert!(!grouped);
        assert!((0..3).all(|k| f.contains(&k)), "{f:?}");
    }

    /// A model's classifier indexes feature columns: a model from another feature layout
    /// (features added, removed or moved since) is refused on load, as is one that does not
    /// say its layout; the shipped models say this build's.
    #[test]
    fn a_model_of_another_feature_layout_is_refused_on_load() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("fixtures/models/trees.json")).unwrap();
        let layout = super::super::features::layout_signature();
        let line = format!("    \"feature_layout\": \"{layout}\",\n");
        assert!(text.contains(&line), "the shipped model records {layout}");
        assert!(crate::vision::Model::from_json_str(&text).is_ok());
        let other = text.replace(&layout, "154 features, names fnv1a64 0123456789abcdef");
        let e = crate::vision::Model::from_json_str(&other)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("classifier.feature_layout") && e.contains(&layout),
            "{e}"
        );
        let absent = text.replace(&line, "");
        let e = crate::vision::Model::from_json_str(&absent)
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent"), "{e}");
    }

    #[test]
    fn snapshot_folders_group_by_minute_and_frame_numbers_by_blocks_of_twenty() {
        // `grassd snapshot` names a folder by its capture time in milliseconds.
        let g = |n: &str| fold_group(n).unwrap();
        assert_eq!(g("front-1766620800000"), g("front-1766620859999"));
        assert_ne!(g("front-1766620800000"), g("front-1766620860000"));
        assert_ne!(g("front-1766620800000"), g("rear-1766620800000"));
        assert_eq!(g("iid000041"), g("iid000059"));
        // Neighbours across a block's edge are in different groups (documented).
        assert_ne!(g("iid000099"), g("iid000103"));
        assert_eq!(fold_group("no-digits"), None);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        /// The interleaved tree walk of `score_rows` (AVX-512 or AVX2 lanes where the CPU has
        /// them, the AVX2 walk alone too, scalar lanes otherwise) equals `score` row by row, bit for bit, for random trees of
        /// depth 1..=8 (the validated range) and any row count. Features and thresholds are
        /// drawn from one small set, so ties, -0.0 against 0.0, infinities, `f32::MAX` (the
        /// padding threshold of unsplit nodes) and NaN features all occur; with `past_end`
        /// one split of the first tree reads past the row's end (NaN in `score`).
        #[test]
        fn interleaved_tree_scoring_equals_scoring_row_by_row(
            depth in 1usize..9, rounds in 0usize..10, dim in 1usize..9, n in 0usize..40,
            past_end in proptest::prelude::any::<bool>(),
            seed in proptest::prelude::any::<u64>(),
        ) {
            let mut state = seed | 1;
            let mut next = move || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state
            };
            // A value in [-1, 1), or with `edges` one time in three a value of EDGES.
            const EDGES: [f32; 7] = [-1.0, -0.0, 0.0, 0.5, 1.0, f32::MAX, f32::INFINITY];
            let mut draw = |edges: bool| {
                let r = next();
                if edges && r % 3 == 0 {
                    EDGES[((r >> 8) % 7) as usize]
                } else {
                    (r >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
                }
            };
            let internal = (1usize << depth) - 1;
            // `past_end`: one split reads feature `dim` (NaN in `score`, the vector walk
            // declines and the scalar lanes score every row).
            let split_feature: Vec<u16> = (0..internal * rounds)
                .map(|i| if past_end && i == internal / 2 { dim as u16 } else { (i * 7 % dim) as u16 })
                .collect();
            let split_threshold: Vec<f32> = (0..internal * rounds).map(|_| draw(true)).collect();
            let leaf: Vec<f32> = (0..(internal + 1) * rounds).map(|_| draw(false)).collect();
            let t = Trees {
                standardizer: ident_standardizer(dim),
                base: 0.25,
                depth,
                split_feature,
                split_threshold,
                leaf,
                params: TreeParams::default(),
            };
            let x: Vec<f32> = (0..n * dim)
                .map(|i| if i % 11 == 5 { f32::NAN } else { draw(true) })
                .collect();
            let mut got = vec![f32::NAN; n];
            t.score_rows(&x, dim, &mut got);
            // The vector walks alone, so that their rows are known to have been checked: as
            // `score_rows` runs them (AVX-512 where the CPU has it), and AVX2 alone.
            let mut lanes = vec![f32::NAN; n];
            let done = super::super::fast_trees::score_rows(&t, &x, dim, &mut lanes);
            let mut avx2_lanes = vec![f32::NAN; n];
            let avx2_done =
                super::super::fast_trees::score_rows_with(&t, &x, dim, &mut avx2_lanes, false);
            proptest::prop_assert_eq!(avx2_done, done);
            // With no trees there is no split to read past the end.
            if depth >= 4 && !(past_end && rounds > 0) && super::super::fast_trees::available() {
                proptest::prop_assert_eq!(done, n / 8 * 8);
            } else {
                proptest::prop_assert_eq!(done, 0);
            }
            proptest::prop_assert!(lanes[done..].iter().all(|v| v.is_nan()), "wrote past {}", done);
            for (i, g) in got.iter().enumerate() {
                let want = t.score(&x[i * dim..(i + 1) * dim]);
                proptest::prop_assert_eq!(g.to_bits(), want.to_bits(), "row {}", i);
                if i < done {
                    proptest::prop_assert_eq!(lanes[i].to_bits(), want.to_bits(), "vector row {}", i);
                    proptest::prop_assert_eq!(avx2_lanes[i].to_bits(), want.to_bits(), "AVX2 row {}", i);
                }
            }
        }
    }

    #[test]
    fn the_minimum_child_hessian_is_capped_for_small_training_sets() {
        // 40 000 blocks: 1 % of 10 000 = 100 > 80, the asked value holds.
        assert_eq!(effective_min_child_hessian(80.0, 40_000), 80.0);
        // 400 blocks: 1 % of 100 = 1.
        assert_eq!(effective_min_child_hessian(80.0, 400), 1.0);
        // A large minimum on a small separable set still learns (uncapped, 80 per child would
        // need more than the whole set's hessian of about 100 on each side of a split).
        let x: Vec<f32> = (0..400).map(|i| i as f32 / 400.0).collect();
        let y: Vec<bool> = x.iter().map(|&v| v > 0.3).collect();
        let s = Samples::new(&x, 1, &y).unwrap();
        let big = TreeParams {
            min_child_hessian: 80.0,
            ..TreeParams::default()
        };
        let t = Trees::train(&s, &[0], big).unwrap();
        let correct = (0..s.len())
            .filter(|&i| (t.score(s.row(i)) > 0.0) == y[i])
            .count();
        assert!(correct >= 396, "{correct}");
    }

    #[test]
    fn a_hand_built_tree_scores_the_leaf_its_comparisons_reach() {
        // One depth-2 tree over a 2-wide row: root x0 >= 0.5, then x1 >= 1.0 (left) or
        // x1 >= -1.0 (right); leaves 1, 2, 3, 4; base 0.5.
        let t = Trees {
            standardizer: ident_standardizer(2),
            base: 0.5,
            depth: 2,
            split_feature: vec![0, 1, 1],
            split_threshold: vec![0.5, 1.0, -1.0],
            leaf: vec![1.0, 2.0, 3.0, 4.0],
            params: TreeParams::default(),
        };
        let rows = [[0.0f32, 0.0], [0.0, 2.0], [1.0, -2.0], [1.0, 0.0]];
        let want = [1.5f32, 2.5, 3.5, 4.5];
        for (r, w) in rows.iter().zip(want) {
            assert_eq!(t.score(r), w, "{r:?}");
        }
        // Nine rows: one full lane group of 8 plus a remainder row.
        let x: Vec<f32> = (0..9).flat_map(|i| rows[i % 4]).collect();
        let mut out = [0f32; 9];
        t.score_rows(&x, 2, &mut out);
        for (i, o) in out.iter().enumerate() {
            assert_eq!(*o, want[i % 4], "row {i}");
        }
    }

    #[test]
    fn training_without_one_class_is_an_error() {
        let x = [1.0f32, 2.0, 3.0];
        let y = [true, true, true];
        let s = Samples::new(&x, 1, &y).unwrap();
        assert!(matches!(
            Logistic::train(&s, &[0], 1.0, true),
            Err(ClassifierError::TooFewSamples {
                class: "not-grass",
                ..
            })
        ));
        assert!(Samples::new(&x, 2, &y).is_err());
    }
}
