//! `grassd train`, `eval`, `segment` and `calibrate`: thin command-line shells around
//! [`crate::vision`] (datasets, training, scoring, panels). They own only argument handling,
//! progress output and turning library errors into bad-input errors that name the file.
//!
//! Reports go to stdout (tables), progress to stderr (a bar when stderr is a terminal, a few
//! percentage lines otherwise).

use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::cli::{check_output_file, check_png_output};
use crate::frame::{self, RgbImage};
use crate::vision::dataset::{self, Layout, Sample, Split};
use crate::vision::eval::Report;
use crate::vision::model::Model;
use crate::vision::stats::Identifier;
use crate::vision::train::{self, AlphaStats, GrassStats};
use crate::vision::{plot, Segmentation, Segmenter, VisionError};

/// Where labelled data comes from (one of the three layouts).
#[derive(Debug, Clone, clap::Args)]
pub struct DataArgs {
    /// Folder of frame folders (rgb.jpg|rgb.png + grass_mask.png) or of class folders of patches.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["images", "masks"])]
    pub data: Option<PathBuf>,
    /// Folder of images, paired by file stem with --masks.
    #[arg(long, value_name = "DIR", requires = "masks")]
    pub images: Option<PathBuf>,
    /// Folder of masks (`<stem>.png` or `<stem>_mask.png`, not both; 255 grass, 0 not, 128
    /// ignore); it may be the --images folder, with `_mask.png` masks.
    #[arg(long, value_name = "DIR", requires = "images")]
    pub masks: Option<PathBuf>,
    /// Layout of --data: auto, frames or patches (folder name starting with "grass" = grass).
    #[arg(long, default_value = "auto", value_parser = ["auto", "frames", "patches"])]
    pub layout: String,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Model file to write (JSON).
    #[arg(long, value_name = "MODEL")]
    pub out: PathBuf,
    /// Block side in pixels.
    #[arg(long, default_value_t = 31)]
    pub block: usize,
    /// Edge threshold on |Prewitt(intensity)|.
    #[arg(long, default_value_t = 21.0)]
    pub edge_threshold: f64,
    /// Vote threshold stored in the model.
    #[arg(long, default_value_t = 0.5)]
    pub vote_threshold: f64,
    /// Identifiers with α at or below this, or no better than chance, get weight 0 (thesis:
    /// 0.75); when none is above it, those better than chance by balanced accuracy are kept
    /// (a warning says so). α is eq. 14: (2·grass recall + obstacle recall) / 3.
    #[arg(long, default_value_t = 0.75)]
    pub min_alpha: f64,
    /// Block classifier the model uses: `thesis` (the weighted vote only) or a learned one over
    /// the richer block features (issue 7; the thesis statistics are trained and kept too).
    #[arg(long, default_value = "trees", value_parser = ["thesis", "mahalanobis", "gaussian-ratio", "logistic", "trees"])]
    pub classifier: String,
    /// Grass recall the learned classifier's threshold is chosen for (out-of-fold scores of
    /// the training + validation frames).
    #[arg(long, default_value_t = crate::vision::operating_point::DEFAULT_GRASS_RECALL)]
    pub target_recall: f64,
    /// Leave the block's image row out of the learned classifier's features: for a camera
    /// whose view differs from the training camera's (e.g. tilted down at the lawn, where
    /// every row is ground); the row prior of a forward-looking camera would reject its upper
    /// rows. Trains no network (the network sees the row).
    #[arg(long)]
    pub no_row: bool,
    /// Leave the coarse colour patch around each block out of the trees' features (the
    /// block statistics alone, as models before it; a little cheaper, less accurate).
    #[arg(long)]
    pub no_patch: bool,
    /// Also store the isolated-cell post-filter (`vision::postfilter::PostFilter`, levels from
    /// the out-of-fold scores): an interior obstacle cell whose 8 neighbours are all
    /// confidently grass is published as grass. Off by default: it can delete a real
    /// one-cell obstacle, and on ycor-dev it changed none of 83 060 blocks.
    #[arg(long)]
    pub postfilter: bool,
    /// Train the small convolutional network that sees the whole frame (`vision::net`)
    /// with a learned classifier other than the default (trees), and average its logit with
    /// the classifier's score. With the trees it is on unless --no-network, --no-row (the
    /// network sees the image row) or patch folders (it learns from whole frames). With the
    /// default two members (--net-members), eight networks are trained (two per fold and two
    /// on every frame), on threads beside the trees: 10.5 and 12 minutes in all in two runs
    /// for ycor-dev's 113 train + validation frames on a fast day on a 2-core machine (7 with
    /// one member; up to 46 with one member on a slow day), against ~10 without on a slow
    /// day.
    #[arg(long, conflicts_with = "no_network")]
    pub network: bool,
    /// Leave the network out: the trees alone (about half the vision step's cost; for a
    /// CPU without AVX2 + FMA, where the network runs plain loops, or a tighter budget; a
    /// little less accurate).
    #[arg(long)]
    pub no_network: bool,
    /// Training epochs of each network [default: 100].
    #[arg(long, conflicts_with = "no_network")]
    pub net_epochs: Option<usize>,
    /// Weight of the network's logit in the score, above 0 and at most 1 [default: 0.5].
    #[arg(long, conflicts_with = "no_network")]
    pub net_blend: Option<f32>,
    /// Seed of the networks' initialisation and augmentation; member i of --net-members uses
    /// this seed + i [default: 0].
    #[arg(long, conflicts_with = "no_network")]
    pub net_seed: Option<u64>,
    /// Networks averaged in the term, 1..=4: each trained alike from the next seed (an
    /// ensemble; each costs its own training time and about 0.16 ms more per 640x480 frame
    /// with AVX2 + FMA). Two by default: the mean takes away the luck of which seed ships;
    /// on held-out frames it was level with the better of two seeds and above the other
    /// [default: 2].
    #[arg(long, conflicts_with = "no_network")]
    pub net_members: Option<usize>,
    /// Train on every frame given: the frames the name hash would hold out as the test split
    /// join the training split. For data whose test frames are kept in another folder (then
    /// `grassd eval --split all` on that folder); without it a fifth of the frames is never
    /// seen by training.
    #[arg(long)]
    pub no_test_split: bool,
}

/// Networks in the term unless --net-members says otherwise.
const DEFAULT_NET_MEMBERS: usize = 2;

/// The network logit's weight in the score unless --net-blend says otherwise.
const DEFAULT_NET_BLEND: f32 = 0.5;

impl TrainArgs {
    /// Whether a network is trained: by default with the trees (unless --no-row: the
    /// network sees the image row in its input), on request (--network) with another learned
    /// classifier, never with --no-network.
    pub fn wants_network(&self) -> bool {
        !self.no_network && (self.network || (self.classifier == "trees" && !self.no_row))
    }

    /// The first option given that only a network uses (--network or a --net-* setting).
    fn network_option(&self) -> Option<&'static str> {
        [
            self.network.then_some("--network"),
            self.net_epochs.map(|_| "--net-epochs"),
            self.net_blend.map(|_| "--net-blend"),
            self.net_seed.map(|_| "--net-seed"),
            self.net_members.map(|_| "--net-members"),
        ]
        .into_iter()
        .flatten()
        .next()
    }
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Model file, or `builtin:thesis` (the default: the thesis's built-in 31x31 model).
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    /// Which frames to score: test (held out from training), val, train or all.
    #[arg(long, default_value = "test", value_parser = ["test", "val", "train", "all"])]
    pub split: String,
    /// Also write the figures as JSON.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Write per-statistic horizontal-vs-vertical scatter plots (PNG) into this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// More models to score side by side on the same blocks (same block size and stride).
    #[arg(long, value_name = "MODEL")]
    pub compare: Vec<PathBuf>,
    /// Write the grass-recall vs obstacle-recall tradeoff curves as a PNG.
    #[arg(long, value_name = "PNG")]
    pub curve: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct SegmentArgs {
    /// Image to segment (PNG or JPEG).
    pub image: PathBuf,
    /// Model file, or `builtin:thesis` (the default: the thesis's built-in 31x31 model).
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    /// Panel PNG to write (input, vote map, mask, overlay).
    #[arg(long, value_name = "PNG", default_value = "segment.png")]
    pub out: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// The model to re-calibrate.
    #[arg(long, value_name = "MODEL")]
    pub model: PathBuf,
    /// Where to write the re-calibrated model.
    #[arg(long, value_name = "MODEL")]
    pub out: PathBuf,
    /// Grass recall to aim for on the new camera.
    #[arg(long, default_value_t = crate::vision::operating_point::DEFAULT_GRASS_RECALL)]
    pub target_recall: f64,
    /// Which frames of the data to use (default: all of them; they are the new camera's).
    #[arg(long, default_value = "all", value_parser = ["test", "val", "train", "all"])]
    pub split: String,
    /// Write the model even when, at the new threshold, it passes most of these frames'
    /// obstacle blocks as grass (without this, such a model is refused and nothing written).
    #[arg(long)]
    pub accept_weak: bool,
}

fn bad(msg: impl Into<String>) -> anyhow::Error {
    super::bad_input(msg)
}

fn load_model(path: Option<&Path>) -> anyhow::Result<(Model, String)> {
    match path {
        Some(p) if p != Path::new(crate::vision::model::BUILTIN_THESIS) => {
            Ok((Model::load_named(p)?, p.display().to_string()))
        }
        _ => Ok((Model::thesis_default(), "built-in thesis model".to_owned())),
    }
}

fn discover(args: &DataArgs) -> anyhow::Result<Vec<Sample>> {
    let r = match (&args.data, &args.images, &args.masks) {
        (Some(d), _, _) => {
            let layout = match args.layout.as_str() {
                "frames" => Layout::Frames,
                "patches" => Layout::Patches,
                _ => Layout::Auto,
            };
            dataset::discover(d, layout)
        }
        (None, Some(i), Some(m)) => dataset::discover_paired(i, m),
        _ => return Err(bad("give --data DIR or --images DIR --masks DIR")),
    };
    r.map_err(|e| bad(crate::error_with_causes(&e)))
}

fn load_sample(s: &Sample) -> anyhow::Result<dataset::Loaded> {
    dataset::load(s).map_err(|e| match e {
        dataset::DatasetError::Frame(f) => anyhow::Error::new(f),
        other => bad(crate::error_with_causes(&other)),
    })
}

/// Segmenters by image size (datasets may mix sizes; each is built once).
struct Segmenters<'m> {
    model: &'m Model,
    model_name: &'m str,
    by_size: HashMap<(usize, usize), Segmenter>,
}

impl<'m> Segmenters<'m> {
    fn new(model: &'m Model, model_name: &'m str) -> Self {
        Self {
            model,
            model_name,
            by_size: HashMap::new(),
        }
    }

    /// The segmenter for `img`, or a bad-input error naming the image and the model.
    fn get(&mut self, img: &RgbImage, path: &Path) -> anyhow::Result<&mut Segmenter> {
        let key = (img.width, img.height);
        if !self.by_size.contains_key(&key) {
            let s = Segmenter::new(self.model, img.width, img.height)
                .map_err(|e| segmenter_error(e, path, self.model_name))?;
            self.by_size.insert(key, s);
        }
        Ok(self.by_size.get_mut(&key).expect("inserted above"))
    }
}

/// The reference camera's frame size: what a model trained on patches is checked at.
const REFERENCE_FRAME: (usize, usize) = (640, 480);

/// Why grassd would refuse to run `model` on `frame` (width, height) frames: a model that
/// calls every block grass even in uniform frames (see
/// [`Segmenter::refuse_if_everything_is_grass`]). `None` when it would run it.
fn unusable_model(model: &Model, frame: (usize, usize)) -> Option<String> {
    Segmenter::new(model, frame.0, frame.1)
        .and_then(|mut s| s.refuse_if_everything_is_grass())
        .err()
        .map(|e| format!("{e} (checked on uniform {}x{} frames)", frame.0, frame.1))
}

fn segmenter_error(e: VisionError, image: &Path, model: &str) -> anyhow::Error {
    match e {
        VisionError::BlockTooLarge { .. } | VisionError::FrameTooSmall { .. } => bad(format!(
            "{}: {e} (block size from {model})",
            image.display()
        )),
        VisionError::InvalidModel { .. } | VisionError::InvalidGrid { .. } => {
            bad(format!("{model}: {e}"))
        }
        other => anyhow::Error::new(other).context(format!("segmenting {}", image.display())),
    }
}

/// A progress bar over images on stderr.
struct Progress {
    label: &'static str,
    total: usize,
    done: usize,
    tty: bool,
    last_tenth: usize,
}

impl Progress {
    fn new(label: &'static str, total: usize) -> Self {
        Self {
            label,
            total,
            done: 0,
            tty: std::io::stderr().is_terminal(),
            last_tenth: 0,
        }
    }

    fn step(&mut self) {
        self.done += 1;
        let mut err = std::io::stderr().lock();
        if self.tty {
            let width = 30;
            let filled = self.done * width / self.total.max(1);
            let _ = write!(
                err,
                "\r{} [{}{}] {}/{}",
                self.label,
                "#".repeat(filled),
                " ".repeat(width - filled),
                self.done,
                self.total
            );
            if self.done == self.total {
                let _ = writeln!(err);
            }
        } else {
            let tenth = self.done * 10 / self.total.max(1);
            if tenth > self.last_tenth || self.done == self.total {
                self.last_tenth = tenth;
                let _ = writeln!(err, "{}: {}/{} images", self.label, self.done, self.total);
            }
        }
    }
}

fn in_split(name: &str, split: &str) -> bool {
    match split {
        "all" => true,
        s => dataset::split_of(name).name() == s,
    }
}

/// Today's UTC date as YYYY-MM-DD (civil-from-days; no date crate needed for provenance).
fn utc_date() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

pub fn train(args: TrainArgs) -> anyhow::Result<()> {
    check_output_file("--out", &args.out)?;
    if let Some(option) = args
        .network_option()
        .filter(|_| args.classifier == "thesis")
    {
        return Err(bad(format!(
            "{option}: the network is averaged with a learned classifier; --classifier thesis has none (use trees, logistic, ...)"
        )));
    }
    if let Some(option) = args.network_option().filter(|_| args.no_row) {
        return Err(bad(format!(
            "{option} with --no-row: the network reads the block's image row (its input's row plane) and cannot leave it out; train without the network for a camera whose view differs"
        )));
    }
    learned::network_plan(&args)?;
    if !(args.target_recall > 0.0 && args.target_recall <= 1.0) {
        return Err(bad(format!(
            "--target-recall {} must be in (0, 1]",
            args.target_recall
        )));
    }
    let subsample = crate::vision::classifier::DEFAULT_SUBSAMPLE;
    if args.classifier != "thesis" && args.block < subsample {
        return Err(bad(format!(
            "--block {}: a learned classifier samples every {subsample}th pixel each way, so the block must be at least {subsample} pixels",
            args.block
        )));
    }
    let samples = discover(&args.data)?;
    let mut base = Model::thesis_default();
    base.block = args.block;
    base.stride = args.block;
    base.edge_threshold = args.edge_threshold;
    base.vote_threshold = args.vote_threshold;
    base.validate()
        .map_err(|r| bad(format!("training options: {r}")))?;
    if !(0.5..1.0).contains(&args.min_alpha) {
        return Err(bad(format!(
            "--min-alpha {}: must be in 0.5..1 (alpha is eq. 14, an identifier's (2 x grass recall + obstacle recall) / 3)",
            args.min_alpha
        )));
    }
    let in_train = |s: &Sample| match dataset::split_of(&s.name) {
        Split::Train => true,
        Split::Test => args.no_test_split,
        Split::Validation => false,
    };
    let train_set: Vec<&Sample> = samples.iter().filter(|s| in_train(s)).collect();
    let mut val_set: Vec<&Sample> = samples
        .iter()
        .filter(|s| dataset::split_of(&s.name) == Split::Validation)
        .collect();
    let test_n = samples.len() - train_set.len() - val_set.len();
    debug_assert!(!args.no_test_split || test_n == 0);
    if train_set.is_empty() {
        return Err(bad(format!(
            "{} samples, none in the training split (60 % by frame-name hash); add more frames",
            samples.len()
        )));
    }
    let mut notes = format!(
        "split by frame-name hash: {} train / {} validation / {} test frames{}",
        train_set.len(),
        val_set.len(),
        test_n,
        if args.no_test_split {
            " (--no-test-split: the test frames are kept elsewhere)"
        } else {
            ""
        }
    );
    if val_set.is_empty() {
        eprintln!(
            "grassd: warning: no validation frames; alpha is estimated on the training split"
        );
        notes += "; no validation frames, alpha from the training split";
        val_set = train_set.clone();
    }

    // Step 1: grass statistics from pure grass blocks of the training split.
    let mut grass = GrassStats::default();
    let mut segs = Segmenters::new(&base, "--block");
    let mut progress = Progress::new("train: grass statistics", train_set.len());
    let mut skipped_small = 0usize;
    for s in &train_set {
        let l = load_sample(s)?;
        progress.step();
        if l.image.width < base.block || l.image.height < base.block {
            skipped_small += 1;
            continue;
        }
        let seg = segs.get(&l.image, &s.image)?;
        seg.compute_stats(l.image.view())?;
        let grid = seg.grid();
        grass.add_frame(&base, &l.image, &grid, seg.stats(), &l.truth);
    }
    if skipped_small == train_set.len() {
        return Err(bad(format!(
            "--block {}: larger than every training image ({} skipped as too small)",
            base.block, skipped_small
        )));
    }
    let mut model = grass.apply(&base).map_err(|r| {
        bad(format!(
            "{}: {r}",
            args.data
                .data
                .as_deref()
                .or(args.data.images.as_deref())
                .unwrap_or(Path::new("?"))
                .display()
        ))
    })?;

    // Step 2: α per identifier (eq. 14) on the validation split.
    let scoring = train::unweighted(&model);
    let mut alpha = AlphaStats::default();
    let mut segs = Segmenters::new(&scoring, "--block");
    let mut progress = Progress::new("train: validation alpha", val_set.len());
    for s in &val_set {
        let l = load_sample(s)?;
        progress.step();
        if l.image.width < base.block || l.image.height < base.block {
            continue;
        }
        let seg = segs.get(&l.image, &s.image)?;
        seg.compute_stats(l.image.view())?;
        let grid = seg.grid();
        alpha.add_frame(&scoring, &grid, seg.stats(), &l.truth);
    }
    let labelled = &alpha.report.combined;
    if labelled.grass() == 0 || labelled.obstacles() == 0 {
        return Err(bad(format!(
            "the validation split ({} frames) has {} grass and {} obstacle blocks: alpha needs both \
             (label more of those frames, or give more frames so the split holds some)",
            val_set.len(),
            labelled.grass(),
            labelled.obstacles()
        )));
    }
    let alphas = alpha.alphas();
    let (weights, strict) =
        train::normalised_weights(&alphas, &alpha.better_than_chance(), args.min_alpha)
            .ok_or_else(|| {
                bad("no identifier is better than chance on the validation split (grass recall + obstacle recall <= 1 for all)")
            })?;
    if !strict {
        eprintln!(
            "grassd: warning: no identifier has alpha > {} (the thesis's rule); kept those better than chance, intensity identifiers included, which the thesis drops",
            args.min_alpha
        );
        notes += &format!(
            "; no alpha > {}, kept identifiers better than chance",
            args.min_alpha
        );
    }
    if skipped_small > 0 {
        notes += &format!("; {skipped_small} training images smaller than the block skipped");
    }
    model.weights = crate::vision::model::Weights::from_array(weights);
    if args.classifier != "thesis" {
        notes += &learned::train_classifier(&mut model, &args, &train_set, &val_set)?;
    }
    model.provenance = crate::vision::model::Provenance {
        dataset: args
            .data
            .data
            .as_ref()
            .map(|d| d.display().to_string())
            .unwrap_or_else(|| {
                format!(
                    "images {} masks {}",
                    args.data
                        .images
                        .as_deref()
                        .unwrap_or(Path::new("?"))
                        .display(),
                    args.data
                        .masks
                        .as_deref()
                        .unwrap_or(Path::new("?"))
                        .display()
                )
            }),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        date: utc_date(),
        notes: format!(
            "{notes}; {} pure grass blocks; alpha on {} validation blocks",
            grass.blocks, alpha.report.blocks
        ),
    };
    // Written all the same: eval and calibrate still measure it (calibrate may lift its
    // threshold), but the daemon would not run it as it is.
    if let Some(why) = unusable_model(&model, REFERENCE_FRAME) {
        eprintln!(
            "grassd: warning: the trained model: {why}: grassd run, check-config and segment would refuse it as it is (re-calibrate it, or train on more frames)"
        );
    }
    model.save(&args.out)?;

    println!(
        "trained {}x{} model -> {}",
        model.block,
        model.block,
        args.out.display()
    );
    println!("{}", model.provenance.notes);
    println!(
        "hue: mean {:.2} sigma {:.2} (k {}, block grass when > {:.0}% of pixels)",
        model.hue.mean,
        model.hue.sigma,
        model.hue.k,
        100.0 * model.hue.min_fraction
    );
    let t = &model.texture;
    println!("{:<12}{:>14}{:>14}{:>6}", "statistic", "mean", "sigma", "k");
    for (name, g) in [
        ("var_h", t.var_h),
        ("var_v", t.var_v),
        ("area_h", t.area_h),
        ("area_v", t.area_v),
        ("centroid_x", t.centroid_x),
        ("centroid_y", t.centroid_y),
        ("mean_h", t.mean_h),
        ("mean_v", t.mean_v),
    ] {
        println!("{:<12}{:>14.4}{:>14.4}{:>6}", name, g.mean, g.sigma, g.k);
    }
    println!("{:<12}{:>10}{:>12}", "identifier", "alpha", "weight");
    for id in Identifier::ALL {
        println!(
            "{:<12}{:>10.4}{:>12.4}",
            id.name(),
            alphas[id.index()],
            weights[id.index()]
        );
    }
    if let Some(c) = &model.classifier {
        learned::print_classifier(c);
    }
    Ok(())
}

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    if let Some(p) = &args.json {
        check_output_file("--json", p)?;
    }
    if let Some(p) = &args.curve {
        check_png_output("--curve", p)?;
    }
    if let Some(p) = args.plots.as_ref().filter(|p| p.exists() && !p.is_dir()) {
        return Err(bad(format!(
            "--plots {}: is a file, not a folder",
            p.display()
        )));
    }
    let (model, model_name) = load_model(args.model.as_deref())?;
    if args.split != "all" && model.provenance.notes.contains("--no-test-split") {
        eprintln!(
            "warning: {model_name} was trained with --no-test-split, on every frame of its training folder: its {} split there is not held out (score it with --split all on a folder of frames it was not trained on)",
            args.split
        );
    }
    let samples: Vec<Sample> = discover(&args.data)?
        .into_iter()
        .filter(|s| in_split(&s.name, &args.split))
        .collect();
    if samples.is_empty() {
        return Err(bad(format!(
            "no frames in the {} split of the data",
            args.split
        )));
    }
    let mut report = Report::new(&model, args.plots.is_some());
    let mut segs = Segmenters::new(&model, &model_name);
    let mut side = learned::SideBySide::new(&model, &model_name, &args.compare)?;
    let mut progress = Progress::new("eval", samples.len());
    for s in &samples {
        let l = load_sample(s)?;
        let seg = segs.get(&l.image, &s.image)?;
        seg.compute_stats(l.image.view())?;
        let grid = seg.grid();
        report.add_frame(&model, &grid, seg.stats(), &l.truth);
        side.add_frame(&l, &s.image)?;
        progress.step();
    }
    if side.labelled_blocks() == 0 {
        return Err(bad(format!(
            "no labelled blocks in the {} frame(s) of the {} split: every block is at least half \"ignore\" (128) in its mask, so nothing can be measured",
            samples.len(),
            args.split
        )));
    }
    println!(
        "model: {model_name} (split {}, {} frames)",
        args.split,
        samples.len()
    );
    println!("{}", report.table2(&model));
    println!("{}", report.table5());
    side.print();
    if let Some(p) = &args.curve {
        side.write_curve(p)?;
    }
    if let Some(p) = &args.json {
        let mut j = report.to_json(&model);
        j["model"] = serde_json::json!(model_name);
        j["split"] = serde_json::json!(args.split);
        side.add_json(&mut j);
        let text = serde_json::to_string_pretty(&j)? + "\n";
        frame::write_atomically(p, text.as_bytes())
            .map_err(|e| bad(format!("--json {}: {e}", p.display())))?;
    }
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).map_err(|e| bad(format!("--plots {}: {e}", dir.display())))?;
        for p in plot::write_all(dir, model.block, &report.points)? {
            println!("plot: {}", p.display());
        }
    }
    Ok(())
}

pub fn segment(args: SegmentArgs) -> anyhow::Result<()> {
    check_png_output("--out", &args.out)?;
    let (model, model_name) = load_model(args.model.as_deref())?;
    let img = crate::frame::load_rgb(&args.image)?;
    let mut seg = Segmenter::new(&model, img.width, img.height)
        .and_then(|mut s| s.refuse_if_everything_is_grass().map(|()| s))
        .map_err(|e| segmenter_error(e, &args.image, &model_name))?;
    let mut out = Segmentation::new(seg.grid());
    seg.segment(img.view(), &mut out)
        .with_context(|| format!("segmenting {}", args.image.display()))?;
    let panel = plot::panel(&img, &out);
    frame::save_rgb_png(&args.out, &panel)?;
    let g = seg.grid();
    let grass = out.grass.iter().filter(|g| **g).count();
    println!(
        "{}: {}x{} blocks of {} px, {grass}/{} grass (vote > {}), panel {}x{} -> {}",
        args.image.display(),
        g.cols,
        g.rows,
        g.block,
        g.len(),
        model.published_vote_threshold(),
        panel.width,
        panel.height,
        args.out.display()
    );
    Ok(())
}

pub fn calibrate(args: CalibrateArgs) -> anyhow::Result<()> {
    learned::calibrate(args)
}

/// Issue 7: the learned block classifiers in `train` / `eval` / `calibrate`.
mod learned {
    use super::*;
    use crate::vision::classifier::{self, BlockClassifier, BlockSet, ClassifierKind, NetFrame};
    use crate::vision::envelope::GrassEnvelope;
    use crate::vision::features::{
        FeatureConfig, FeatureExtractor, FIRST_PATCH_FEATURE, NUM_FEATURES,
    };
    use crate::vision::net;
    use crate::vision::operating_point::{self as op, CurvePoint, Metrics};
    use crate::vision::{stats, BlockGrid};

    /// Feature rows and labels of the labelled blocks of `samples` (and each frame's network
    /// input and target when `network`).
    fn gather(
        samples: &[&Sample],
        block: usize,
        stride: usize,
        cfg: FeatureConfig,
        label: Option<&'static str>,
        network: bool,
    ) -> anyhow::Result<BlockSet> {
        let mut set = BlockSet::default();
        let mut by_size: HashMap<(usize, usize), (FeatureExtractor, Vec<f32>)> = HashMap::new();
        let mut progress = label.map(|l| Progress::new(l, samples.len()));
        for s in samples {
            let l = load_sample(s)?;
            if let Some(p) = &mut progress {
                p.step();
            }
            let (w, h) = (l.image.width, l.image.height);
            if w < block || h < block {
                continue;
            }
            let grid = BlockGrid::new(w, h, block, stride)
                .map_err(|e| segmenter_error(e, &s.image, "--block"))?;
            let (fx, buf) = match by_size.entry((w, h)) {
                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::hash_map::Entry::Vacant(e) => {
                    let fx = FeatureExtractor::new(w, h, block, stride, cfg)
                        .map_err(|e| bad(format!("{}: {e}", s.image.display())))?;
                    let n = fx.output_len();
                    e.insert((fx, vec![0.0; n]))
                }
            };
            fx.extract(l.image.view(), buf)
                .map_err(|e| bad(format!("{}: {e}", s.image.display())))?;
            set.add_frame(
                buf,
                grid.cols,
                grid.rows,
                (0..grid.len()).map(|i| dataset::block_counts(&l.truth, &grid, i).is_grass()),
            );
            if network {
                set.set_network_input(network_frame(&l, block, stride).ok_or_else(|| {
                    bad(format!(
                        "{}: {w}x{h} is too small to train the network on (at least {}x{} \
                         pixels: one cell of its output; or train with --no-network)",
                        s.image.display(),
                        net::OUT_SCALE,
                        net::OUT_SCALE
                    ))
                })?);
            }
        }
        Ok(set)
    }

    /// The network training `args` ask for (`--network`), its options checked.
    pub(super) fn network_plan(
        args: &TrainArgs,
    ) -> anyhow::Result<Option<classifier::NetworkPlan>> {
        if !args.wants_network() {
            if let Some(option) = args.network_option() {
                return Err(bad(format!(
                    "{option} sets up the network, which --classifier {} trains only with \
                     --network (the trees train it by default)",
                    args.classifier
                )));
            }
            return Ok(None);
        }
        let blend = args.net_blend.unwrap_or(DEFAULT_NET_BLEND);
        if !(blend > 0.0 && blend <= 1.0) {
            return Err(bad(format!(
                "--net-blend {blend}: must be above 0 and at most 1"
            )));
        }
        let epochs = args
            .net_epochs
            .unwrap_or(net::TrainParams::default().epochs);
        if !(1..=10_000).contains(&epochs) {
            return Err(bad(format!("--net-epochs {epochs}: must be 1..=10000")));
        }
        let members = args.net_members.unwrap_or(DEFAULT_NET_MEMBERS);
        if !(1..=net::MAX_MEMBERS).contains(&members) {
            return Err(bad(format!(
                "--net-members {members}: must be 1..={}",
                net::MAX_MEMBERS
            )));
        }
        Ok(Some(classifier::NetworkPlan {
            train: net::TrainParams {
                epochs,
                seed: args.net_seed.unwrap_or(net::TrainParams::default().seed),
                ..net::TrainParams::default()
            },
            blend,
            members,
        }))
    }

    /// The network's input and dense target of one loaded frame; `None` when the frame is
    /// smaller than one cell of the network's output (its target would be empty).
    fn network_frame(l: &dataset::Loaded, block: usize, stride: usize) -> Option<NetFrame> {
        let (w, h) = (l.image.width, l.image.height);
        if w < net::OUT_SCALE || h < net::OUT_SCALE {
            return None;
        }
        let target = match &l.truth {
            dataset::Truth::Mask(m) => net::Target::from_mask(&m.data, w, h),
            dataset::Truth::Whole { grass } => {
                net::Target::from_mask(&vec![if *grass { 255 } else { 0 }; w * h], w, h)
            }
        };
        let mut tiles = net::TileMeans::default();
        if !tiles.compute(&l.image.data, w, h) {
            return None;
        }
        let mut input = net::Map::default();
        tiles.expand_into(&mut input);
        Some(NetFrame {
            example: net::Example { input, target },
            tiles,
            block,
            stride,
        })
    }

    /// Trains the classifier `args.classifier` into `model` on the training + validation
    /// frames, threshold from out-of-fold scores ([`classifier::learn_kfold`]); returns a
    /// provenance note. The test split stays unseen.
    pub(super) fn train_classifier(
        model: &mut Model,
        args: &TrainArgs,
        train_set: &[&Sample],
        val_set: &[&Sample],
    ) -> anyhow::Result<String> {
        let kind = ClassifierKind::parse(&args.classifier)
            .ok_or_else(|| bad(format!("unknown classifier {}", args.classifier)))?;
        let network = network_plan(args)?;
        // The network learns a frame's context and its rows from whole frames with masks;
        // patches of one surface each teach it neither, so the default leaves it out there.
        let patches = train_set
            .iter()
            .chain(val_set)
            .any(|s| matches!(s.label, dataset::Label::Class { .. }));
        let network = match network {
            Some(_) if patches && !args.network => {
                eprintln!(
                    "train: patch folders: the trees alone (the frame network learns from whole frames with masks; --network trains it anyway)"
                );
                None
            }
            Some(plan) if patches => {
                eprintln!(
                    "warning: --network on patch folders: the frame network learns from whole frames; on patches of one surface each it sees neither a frame's context nor its rows"
                );
                Some(plan)
            }
            plan => plan,
        };
        let mut feature_set = if args.no_row {
            kind.features_without_row()
        } else {
            kind.default_features()
        };
        if args.no_patch {
            feature_set.retain(|&f| f < FIRST_PATCH_FEATURE);
        }
        let cfg = FeatureConfig {
            subsample: classifier::DEFAULT_SUBSAMPLE,
            coarse_patch: feature_set.iter().any(|&f| f >= FIRST_PATCH_FEATURE),
            ..FeatureConfig::default()
        };
        let mut pool: Vec<&Sample> = train_set.to_vec();
        for s in val_set {
            if !pool.iter().any(|p| p.name == s.name) {
                pool.push(s);
            }
        }
        let names: Vec<&str> = pool.iter().map(|s| s.name.as_str()).collect();
        let (folds, grouped) = classifier::assign_folds(&names, classifier::KFOLD);
        if !grouped {
            eprintln!(
                "warning: train: the frames' names give no groups that fill {} folds, so each frame is its own group: \
                 neighbouring near-duplicate frames may sit on both sides of a fold and flatter the out-of-fold figures",
                classifier::KFOLD
            );
        }
        let mut frames = Vec::new();
        let mut blocks = 0;
        let mut progress = Progress::new("train: block features", pool.len());
        for (s, fold) in pool.iter().zip(folds) {
            let set = gather(
                std::slice::from_ref(s),
                model.block,
                model.stride,
                cfg,
                None,
                network.is_some(),
            )?;
            progress.step();
            blocks += set.len();
            frames.push((fold, set));
        }
        let chosen_on = format!(
            "{}-fold out-of-fold scores of the train + validation splits ({} frames, {blocks} blocks; {})",
            classifier::KFOLD,
            pool.len(),
            if grouped {
                "folds group frame numbers in blocks of 20, snapshot times by minute"
            } else {
                "folds by frame: the names gave no groups"
            }
        );
        // The fit prints nothing until it ends: say what it is doing and roughly how long.
        eprintln!(
            "train: fitting the {} classifier {}-fold{}",
            args.classifier,
            classifier::KFOLD,
            match &network {
                Some(plan) => {
                    let nets = (classifier::KFOLD + 1) * plan.members;
                    format!(
                        " and {nets} frame networks alongside (~{} min of CPU for {} epochs)",
                        // Measured: ~50 ms per frame and epoch on one core.
                        (pool.len() * plan.train.epochs * nets * 50 / 1000 / 60).max(1),
                        plan.train.epochs
                    )
                }
                None => String::new(),
            }
        );
        let mut bc = classifier::learn_kfold(
            kind,
            cfg,
            &feature_set,
            &frames,
            classifier::KFOLD,
            args.target_recall,
            &chosen_on,
            network,
        )
        .map_err(|e| bad(crate::error_with_causes(&e)))?;
        if !args.postfilter {
            bc.postfilter = crate::vision::postfilter::PostFilter::disabled();
        }
        let m = &bc.operating_point.metrics;
        let note = format!(
            "; classifier {} trained on {blocks} blocks of {} frames, threshold {:.4} for grass recall {} chosen on {}: grass recall {:.3}, obstacle recall {:.3}, AUC {:.3}",
            bc.name(),
            pool.len(),
            bc.threshold(),
            args.target_recall,
            chosen_on,
            m.grass_recall,
            m.obstacle_recall,
            bc.operating_point.auc
        );
        // Only the trees ever read the patch, so only they can be "without" it.
        let no_patch = kind == ClassifierKind::Trees && !cfg.coarse_patch;
        let note = match (args.no_row, no_patch) {
            (true, false) => note + " (without the image-row feature)",
            (true, true) => note + " (without the image-row feature and the coarse patch)",
            (false, false) => note,
            (false, true) => note + " (without the coarse patch)",
        };
        if m.grass_recall + 1e-9 < args.target_recall {
            eprintln!(
                "warning: no threshold reaches grass recall {} on the out-of-fold scores ({:.3} at the lowest): more held-out grass lies outside the grass envelope, or scores -inf, than the target allows; the classifier then decides nothing the envelope does not",
                args.target_recall, m.grass_recall
            );
        }
        let note = match (&bc.network, &network) {
            (Some(n), Some(plan)) if n.nets.len() == 1 => format!(
                "{note}; averaged with the frame network (vision::net, {} epochs, seed {}, blend {}; one network per fold for the threshold)",
                plan.train.epochs, plan.train.seed, n.blend
            ),
            (Some(n), Some(plan)) => format!(
                "{note}; averaged with the mean of {} frame networks (vision::net, {} epochs, seeds {}..={}, blend {}; as many per fold for the threshold)",
                n.nets.len(),
                plan.train.epochs,
                plan.train.seed,
                plan.train.seed + n.nets.len() as u64 - 1,
                n.blend
            ),
            _ => note,
        };
        model.classifier = Some(bc);
        Ok(note)
    }

    pub(super) fn print_classifier(c: &BlockClassifier) {
        let m = &c.operating_point.metrics;
        if let Some(e) = &c.envelope {
            println!(
                "grass envelope: {} ranges{} from {} grass blocks",
                e.bounds.len(),
                if e.colour_or_texture.is_some() {
                    " and the colour-or-texture bound"
                } else {
                    ""
                },
                e.grass_blocks
            );
        }
        println!(
            "classifier {}: threshold {:.4} (target grass recall {}, chosen on the {}); validation grass recall {:.3}, obstacle recall {:.3}, balanced accuracy {:.3}, grass IoU {:.3}, AUC {:.3}",
            c.name(),
            c.threshold(),
            c.operating_point.target_grass_recall,
            c.operating_point.chosen_on,
            m.grass_recall,
            m.obstacle_recall,
            m.balanced_accuracy,
            m.grass_iou,
            c.operating_point.auc
        );
    }

    /// One classifier scored in `eval`.
    struct Entry {
        name: String,
        model: Model,
        model_name: String,
        /// Score the learned classifier (else the thesis vote).
        learned: bool,
        segs: HashMap<(usize, usize), (Segmenter, Segmentation)>,
        scores: Vec<f32>,
        decided: Vec<bool>,
    }

    impl Entry {
        /// The learned classifier's stored operating point (none for the thesis vote, whose
        /// threshold is a vote share).
        fn operating_point(&self) -> Option<&op::OperatingPoint> {
            match (&self.model.classifier, self.learned) {
                (Some(c), true) => Some(&c.operating_point),
                _ => None,
            }
        }

        fn threshold(&self) -> f32 {
            match (&self.model.classifier, self.learned) {
                (Some(c), true) => c.threshold(),
                // Vote must be strictly above vote_threshold: the next f32 up is the lowest
                // score called grass.
                _ => next_up(self.model.vote_threshold as f32),
            }
        }
    }

    /// How far a stored threshold's grass recall on the scored frames may sit from the target
    /// it was chosen for before `eval` says so: 1.5 points, about twice the standard error of
    /// ycor-dev's 26 grouped test frames (0.6-0.8 points, bootstrapped by frames and by groups
    /// of neighbours). Beyond it the operating point did not carry over to these frames.
    const OFF_TARGET: f64 = 0.015;

    /// A note when `grass_recall`, reached at the stored threshold, is off the grass recall
    /// `target` it was aimed at by more than [`OFF_TARGET`]; which side matters: above it,
    /// more obstacle blocks pass as grass than the target means.
    pub(super) fn off_target(name: &str, grass_recall: f64, target: f64) -> Option<String> {
        let side = if grass_recall > target + OFF_TARGET {
            "so more obstacle blocks pass as grass than the target means"
        } else if grass_recall < target - OFF_TARGET {
            "so more grass is called obstacle than the target means"
        } else {
            return None;
        };
        Some(format!(
            "note: {name} keeps {:.1} % of these frames' grass at its stored threshold, which was chosen to keep {:.1} %, {side}; `grassd calibrate --model M --data DIR --out M2` re-chooses it on labelled frames of this camera (score the result on other frames)",
            100.0 * grass_recall,
            100.0 * target
        ))
    }

    fn next_up(x: f32) -> f32 {
        if x.is_nan() || x == f32::INFINITY {
            return x;
        }
        let b = x.to_bits();
        f32::from_bits(if x == 0.0 {
            1
        } else if x > 0.0 {
            b + 1
        } else {
            b - 1
        })
    }

    /// Every classifier of the evaluated (and `--compare`) models on the same blocks.
    pub(super) struct SideBySide {
        entries: Vec<Entry>,
        labels: Vec<bool>,
        /// End of each frame's blocks in `labels` (and every entry's scores).
        frame_ends: Vec<usize>,
    }

    impl SideBySide {
        /// Blocks with a label (not mostly "ignore") seen so far.
        pub(super) fn labelled_blocks(&self) -> usize {
            self.labels.len()
        }

        pub(super) fn new(
            model: &Model,
            model_name: &str,
            compare: &[PathBuf],
        ) -> anyhow::Result<Self> {
            let mut models = vec![(model.clone(), model_name.to_owned())];
            for p in compare {
                let m = Model::load_named(p)?;
                if (m.block, m.stride) != (model.block, model.stride) {
                    return Err(bad(format!(
                        "{}: block {} stride {} differs from {model_name}'s block {} stride {} (side by side needs the same blocks)",
                        p.display(),
                        m.block,
                        m.stride,
                        model.block,
                        model.stride
                    )));
                }
                models.push((m, p.display().to_string()));
            }
            let mut entries = Vec::new();
            for (m, name) in models {
                let mut thesis = m.clone();
                thesis.classifier = None;
                entries.push(Entry {
                    name: format!("thesis vote ({name})"),
                    model: thesis,
                    model_name: name.clone(),
                    learned: false,
                    segs: HashMap::new(),
                    scores: Vec::new(),
                    decided: Vec::new(),
                });
                if let Some(c) = &m.classifier {
                    entries.push(Entry {
                        name: format!("{} ({name})", c.name()),
                        model: m.clone(),
                        model_name: name,
                        learned: true,
                        segs: HashMap::new(),
                        scores: Vec::new(),
                        decided: Vec::new(),
                    });
                }
            }
            Ok(Self {
                entries,
                labels: Vec::new(),
                frame_ends: Vec::new(),
            })
        }

        pub(super) fn add_frame(&mut self, l: &dataset::Loaded, path: &Path) -> anyhow::Result<()> {
            let key = (l.image.width, l.image.height);
            let mut grid = None;
            for e in &mut self.entries {
                if !e.segs.contains_key(&key) {
                    let seg = Segmenter::new(&e.model, key.0, key.1)
                        .map_err(|err| segmenter_error(err, path, &e.model_name))?;
                    let out = Segmentation::new(seg.grid());
                    e.segs.insert(key, (seg, out));
                }
                let (seg, out) = e.segs.get_mut(&key).expect("inserted above");
                let g = seg.grid();
                grid = Some(g);
                seg.segment(l.image.view(), out)
                    .with_context(|| format!("segmenting {}", path.display()))?;
                let n = g.block_area();
                for i in 0..g.len() {
                    if dataset::block_counts(&l.truth, &g, i).is_grass().is_none() {
                        continue;
                    }
                    let score = match seg.learned() {
                        Some(lp) if e.learned => lp.scores()[i],
                        _ => {
                            stats::classify(&e.model, &e.model.weight_array(), &seg.stats()[i], n).0
                        }
                    };
                    e.scores.push(score);
                    e.decided.push(out.grass[i]);
                }
            }
            if let Some(g) = grid {
                for i in 0..g.len() {
                    if let Some(t) = dataset::block_counts(&l.truth, &g, i).is_grass() {
                        self.labels.push(t);
                    }
                }
            }
            self.frame_ends.push(self.labels.len());
            Ok(())
        }

        fn rows(&self) -> Vec<(&Entry, Metrics, f64, Vec<CurvePoint>)> {
            self.entries
                .iter()
                .map(|e| {
                    let m = Metrics::from_decisions(&e.decided, &self.labels);
                    let auc = op::roc_auc(&e.scores, &self.labels);
                    (e, m, auc, op::tradeoff_curve(&e.scores, &self.labels, 100))
                })
                .collect()
        }

        /// The entry's figures at the highest threshold that keeps `target` of these grass
        /// blocks (scores alone, as the spread and the envelope left them): the comparison at
        /// equal grass recall that thresholds chosen elsewhere do not give. `None` without grass.
        fn at_grass_recall(&self, e: &Entry, target: f64) -> Option<(f32, Metrics)> {
            let t = op::threshold_for_grass_recall(&e.scores, &self.labels, target).ok()?;
            Some((t, op::metrics_at(&e.scores, &self.labels, t)))
        }

        pub(super) fn print(&self) {
            println!("side by side ({} blocks; decisions as the pipeline makes them, post-filter included):", self.labels.len());
            println!(
                "{:<44}{:>11}{:>8}{:>8}{:>8}{:>8}{:>8}{:>10}",
                "classifier", "threshold", "grassR", "obstR", "balAcc", "IoU", "AUC", "obstR@.95"
            );
            for (e, m, auc, _) in self.rows() {
                // "-" where no threshold keeps 95 % of the grass (the envelope vetoed more).
                let at = self
                    .at_grass_recall(e, op::DEFAULT_GRASS_RECALL)
                    .filter(|(_, m)| m.grass_recall >= op::DEFAULT_GRASS_RECALL)
                    .map_or("-".to_owned(), |(_, m)| format!("{:.3}", m.obstacle_recall));
                println!(
                    "{:<44}{:>11.4}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>10}",
                    e.name,
                    e.threshold(),
                    m.grass_recall,
                    m.obstacle_recall,
                    m.balanced_accuracy,
                    m.grass_iou,
                    auc,
                    at
                );
            }
            println!(
                "(obstR@.95: obstacle recall at the highest threshold that keeps 95 % of these grass blocks, from the scores, before any post-filter; \"-\" where none does; the JSON has 0.95, 0.96 and 0.97 with the grass recall reached)"
            );
            for (e, m, ..) in self.rows() {
                // The grass recall the threshold was aimed at: the target, plus calibrate's
                // small-sample margin where it added one.
                let aimed = e.operating_point().map(|p| p.effective_target);
                if let Some(note) = aimed.and_then(|t| off_target(&e.name, m.grass_recall, t)) {
                    println!("{note}");
                }
            }
        }

        /// Grass recalls `eval` reads each classifier's obstacle recall at (JSON `at_grass_recall`).
        const AT_GRASS_RECALL: [f64; 3] = [0.95, 0.96, 0.97];

        pub(super) fn write_curve(&self, path: &Path) -> anyhow::Result<()> {
            let rows = self.rows();
            let curves: Vec<Vec<CurvePoint>> = rows.iter().map(|r| r.3.clone()).collect();
            let img = op::render_tradeoff(&curves, 480);
            frame::save_rgb_png(path, &img)?;
            println!(
                "tradeoff curve (x grass recall, y obstacle recall, dashed x = 0.95) -> {}",
                path.display()
            );
            for (i, (e, ..)) in rows.iter().enumerate() {
                let c = op::CURVE_COLOURS[i % op::CURVE_COLOURS.len()];
                println!("  rgb({},{},{}): {}", c[0], c[1], c[2], e.name);
            }
            Ok(())
        }

        /// Adds `classifiers` (every entry with figures, AUC and curve) and `auc`; when the
        /// evaluated model has a learned classifier, `combined` becomes its figures (the model's
        /// actual decision) and the thesis vote's move to `thesis_vote`.
        pub(super) fn add_json(&self, j: &mut serde_json::Value) {
            let rows = self.rows();
            let list: Vec<serde_json::Value> = rows
                .iter()
                .map(|(e, m, auc, curve)| {
                    let at: Vec<serde_json::Value> = Self::AT_GRASS_RECALL
                        .iter()
                        .filter_map(|&target| {
                            let (t, m) = self.at_grass_recall(e, target)?;
                            Some(serde_json::json!({
                                "target": target, "threshold": t,
                                "grass_recall": m.grass_recall, "obstacle_recall": m.obstacle_recall,
                            }))
                        })
                        .collect();
                    serde_json::json!({
                        "name": e.name, "model": e.model_name, "learned": e.learned,
                        "threshold": e.threshold(), "grass_recall": m.grass_recall,
                        "obstacle_recall": m.obstacle_recall, "balanced_accuracy": m.balanced_accuracy,
                        "grass_iou": m.grass_iou, "tp": m.tp, "fn": m.fn_, "fp": m.fp, "tn": m.tn,
                        "auc": auc, "at_grass_recall": at, "curve": curve,
                        "target_grass_recall": e.operating_point().map(|p| p.target_grass_recall),
                        "effective_target": e.operating_point().map(|p| p.effective_target),
                    })
                })
                .collect();
            if let Some((_, _, auc, _)) = rows.first() {
                j["thesis_vote_auc"] = serde_json::json!(auc);
                j["auc"] = serde_json::json!(auc);
            }
            if let Some((e, m, auc, _)) = rows
                .get(1)
                .filter(|r| r.0.learned && r.0.model_name == rows[0].0.model_name)
            {
                j["thesis_vote"] = j["combined"].clone();
                j["combined"] = serde_json::json!({
                    "grass_recall": m.grass_recall, "obstacle_recall": m.obstacle_recall,
                    "balanced_accuracy": m.balanced_accuracy, "grass_iou": m.grass_iou,
                    "tp": m.tp, "fn": m.fn_, "fp": m.fp, "tn": m.tn, "classifier": e.model.classifier.as_ref().map(|c| c.name()),
                });
                j["auc"] = serde_json::json!(auc);
            }
            j["classifiers"] = serde_json::Value::Array(list);
        }
    }

    /// `grassd calibrate`: a new operating threshold for a new camera from its labelled frames.
    pub(super) fn calibrate(args: CalibrateArgs) -> anyhow::Result<()> {
        let mut model = Model::load_named(&args.model)?;
        if !(args.target_recall > 0.0 && args.target_recall <= 1.0) {
            return Err(bad(format!(
                "--target-recall {} must be in (0, 1]",
                args.target_recall
            )));
        }
        let model_name = args.model.display().to_string();
        let samples: Vec<Sample> = discover(&args.data)?
            .into_iter()
            .filter(|s| in_split(&s.name, &args.split))
            .collect();
        if samples.is_empty() {
            return Err(bad(format!(
                "no frames in the {} split of the data",
                args.split
            )));
        }
        check_output_file("--out", &args.out)?;
        // A patch is one surface without its frame: the network's score of it is not the one
        // it gives on the camera, and a threshold chosen on it is wrong there (seen: -5.12 to
        // -0.72 for the default model).
        let on_patches = samples
            .iter()
            .any(|s| matches!(s.label, dataset::Label::Class { .. }));
        if let (true, Some(c)) = (on_patches, &model.classifier) {
            if c.network.is_some() {
                return Err(bad(format!(
                    "{model_name} averages a frame network, which sees whole frames: patch folders cannot calibrate it (give frame folders, or --images with --masks)"
                )));
            }
            if c.features.coarse_patch {
                eprintln!(
                    "warning: {model_name}'s coarse colour patch sees the frame around each block, on patch folders only the patch: unless it was trained on patches too, the threshold chosen here will not hold on the camera (frame folders, or --images with --masks, calibrate it as it runs)"
                );
            }
        }
        let (widened, held_out) = match widen_envelope(&mut model, &model_name, &samples)? {
            Some((w, h)) => (Some(w), Some(h)),
            None => (None, None),
        };
        let mut side = SideBySide::new(&model, &model_name, &[])?;
        let mut progress = Progress::new("calibrate", samples.len());
        let mut frame_sizes = std::collections::BTreeSet::new();
        for s in &samples {
            let l = load_sample(s)?;
            frame_sizes.insert((l.image.width, l.image.height));
            side.add_frame(&l, &s.image)?;
            progress.step();
        }
        // The entry that decides for this model: the learned classifier if any, else the vote.
        let Some(e) = side
            .entries
            .iter()
            .find(|e| e.learned == model.classifier.is_some())
        else {
            return Err(bad(format!("{model_name}: nothing to calibrate")));
        };
        let before = Metrics::from_decisions(&e.decided, &side.labels);
        let chosen_on = format!(
            "{}{} frames ({} blocks) of {}",
            op::CALIBRATED_ON,
            op::labelled_frames(&side.frame_ends),
            side.labels.len(),
            args.data
                .data
                .as_deref()
                .or(args.data.images.as_deref())
                .unwrap_or(Path::new("?"))
                .display()
        );
        if side.labels.is_empty() {
            return Err(bad(format!(
                "{chosen_on}: no labelled block: every block is mostly ignore (128) in the masks"
            )));
        }
        if !side.labels.iter().any(|g| !g) {
            // The threshold is chosen on grass alone; what it passes of obstacles must be seen.
            return Err(bad(format!(
                "{chosen_on}: no obstacle blocks, so what the new threshold lets through cannot be measured; label frames that show obstacles too"
            )));
        }
        // With an envelope and two frames or more, each frame's blocks as a frame the model
        // was not calibrated on would be scored (leave one frame out); else as the model,
        // widened to them, scores them (one frame has no other to be checked against).
        let held_out = held_out.filter(|h| op::labelled_frames(&h.frame_ends) >= 2);
        let (scores, labels, frame_ends) = match &held_out {
            Some(h) => (&h.scores, &h.grass, &h.frame_ends),
            None => (&e.scores, &side.labels, &side.frame_ends),
        };
        if labels != &side.labels {
            return Err(bad(format!(
                "{chosen_on}: {} labelled blocks scored for the envelope, {} for the classifier (a frame changed while calibrate read it?)",
                labels.len(),
                side.labels.len()
            )));
        }
        let point = op::recalibrate(scores, labels, args.target_recall, &chosen_on).map_err(
            |err| match err {
                op::OperatingPointError::NoGrass if labels.contains(&true) => bad(format!(
                    "{chosen_on}: every labelled grass block of each frame falls outside the grass envelope widened to the other frames' grass, so no frame shows what the next frame's grass looks like; label more frames of this camera"
                )),
                err => bad(format!("{chosen_on}: {err}")),
            },
        )?;
        let next = op::frame_interval(
            scores,
            labels,
            frame_ends,
            args.target_recall,
            op::FRAME_RESAMPLES,
            FRAME_BOOTSTRAP_SEED,
        )
        .map_err(|err| bad(format!("{chosen_on}: {err}")))?;
        let next_text = format!(
            "grass recall {:.3}-{:.3}, obstacle recall {:.3}-{:.3}",
            next.grass_recall.0,
            next.grass_recall.1,
            next.obstacle_recall.0,
            next.obstacle_recall.1
        );
        let old = e.threshold();
        // Both halves of "before -> after" on the same scores: held out where they are.
        let before = match &held_out {
            Some(h) => op::metrics_at(&h.scores, &h.grass, old),
            None => before,
        };
        let weak = point.metrics.obstacle_recall < WEAK_OBSTACLE_RECALL;
        if weak && !args.accept_weak {
            return Err(bad(format!(
                "{chosen_on}: at the threshold for grass recall {:.3} the model passes {:.0} % of these frames' obstacle blocks as grass: it does not tell this camera's obstacles from its grass. Nothing written; train a model on this camera's frames (grassd train), or pass --accept-weak to write it anyway",
                point.metrics.grass_recall,
                (1.0 - point.metrics.obstacle_recall) * 100.0
            )));
        }
        match &mut model.classifier {
            Some(c) => {
                // Re-levelled for the new camera only where the model uses it at all.
                if !c.postfilter.is_disabled() {
                    c.postfilter =
                        crate::vision::postfilter::PostFilter::from_validation(scores, labels);
                }
                c.operating_point = point.clone();
            }
            None => {
                // The vote is grass when strictly above the threshold: just below the chosen one.
                let t = (point.threshold as f64 - 1e-6).clamp(0.0, 1.0);
                model.vote_threshold = t;
            }
        }
        model.provenance.notes += &format!(
            "; re-calibrated: threshold {old:.4} -> {:.4} ({chosen_on}, target grass recall {}, effective {:.4})",
            point.threshold, args.target_recall, point.effective_target
        );
        if next.frames >= 2 {
            model.provenance.notes += &format!(
                "; on the camera's next frames, by a bootstrap of calibrating on {} frames like these ({:.0} % interval): {next_text}",
                next.frames,
                op::FRAME_INTERVAL_LEVEL * 100.0
            );
        }
        if let Some(w) = widened.as_ref().filter(|w| w.changed) {
            model.provenance.notes += &format!(
                "; grass envelope widened to {} labelled grass blocks ({} were outside it, {} still are)",
                w.grass, w.outside, w.still_outside
            );
        }
        // Checked at each of the camera's frame sizes given (a patch folder has none: the
        // reference's). A re-calibrated model is made to run on the camera: never one grassd
        // would refuse, whatever --accept-weak says.
        if on_patches || frame_sizes.is_empty() {
            frame_sizes = [REFERENCE_FRAME].into();
        }
        if let Some(why) = frame_sizes
            .iter()
            .find_map(|&size| unusable_model(&model, size))
        {
            return Err(bad(format!(
                "{model_name} re-calibrated: {why}; nothing written to {}: grassd would refuse to run it",
                args.out.display()
            )));
        }
        model.save(&args.out)?;
        println!("{model_name} -> {}", args.out.display());
        if let Some(w) = &widened {
            if w.changed {
                println!(
                    "grass envelope: {} of these frames' {} labelled grass blocks were outside the model's; widened to take them in{}: {}",
                    w.outside,
                    w.grass,
                    if w.still_outside > 0 {
                        format!(
                            " bar the {} most extreme (0.1 % at each end of a range, left out in case they are labelling slips; they stay obstacles)",
                            w.still_outside
                        )
                    } else {
                        String::new()
                    },
                    w.moved.join(", ")
                );
            } else if w.outside > 0 {
                println!(
                    "grass envelope: {} of these frames' {} labelled grass blocks were outside the model's, all among the most extreme 0.1 % at each end of a range (left out in case they are labelling slips; they stay obstacles); envelope unchanged",
                    w.outside, w.grass
                );
            } else {
                println!(
                    "grass envelope: 0 of these frames' {} labelled grass blocks were outside the model's; envelope unchanged",
                    w.grass
                );
            }
        }
        println!(
            "on these frames{}: before grass recall {:.3} obstacle recall {:.3} (threshold {old:.4}); after grass recall {:.3} obstacle recall {:.3} (threshold {:.4}, aimed at {:.4} for {} blocks)",
            if held_out.is_some() {
                ", each checked against the grass envelope widened to the other frames' grass"
            } else if widened.as_ref().is_some_and(|w| w.changed) {
                ", with the grass envelope widened to them"
            } else {
                ""
            },
            before.grass_recall,
            before.obstacle_recall,
            point.metrics.grass_recall,
            point.metrics.obstacle_recall,
            point.threshold,
            point.effective_target,
            side.labels.len(),
        );
        if next.frames >= 2 {
            println!(
                "on this camera's next frames, by a bootstrap of calibrating on {} frames like these ({:.0} % interval): {next_text}",
                next.frames,
                op::FRAME_INTERVAL_LEVEL * 100.0
            );
        } else {
            println!(
                "on this camera's next frames: not estimated (one frame with labelled blocks shows nothing of how frames differ)"
            );
        }
        if next.frames < MIN_CALIBRATION_FRAMES {
            eprintln!(
                "warning: only {} frame(s) with labelled blocks: too few to tell how this camera's next frames will differ{}; label at least {MIN_CALIBRATION_FRAMES}, better 10-20 spread over the places and light it mows",
                next.frames,
                if held_out.is_none() && widened.as_ref().is_some_and(|w| w.changed) {
                    ", or what the grass envelope widened to them will cost on them"
                } else {
                    ""
                }
            );
        }
        if held_out.is_some() {
            let grass = labels.iter().filter(|&&g| g).count();
            let vetoed = scores
                .iter()
                .zip(labels)
                .filter(|(&s, &g)| g && op::is_vetoed(s))
                .count();
            let share = vetoed as f64 / grass.max(1) as f64;
            println!(
                "grass envelope, each frame checked against it widened to the other frames' grass: {vetoed} of {grass} labelled grass blocks outside ({:.1} %)",
                share * 100.0
            );
            if share > 1.0 - args.target_recall {
                eprintln!(
                    "warning: on a frame it was not widened to, the grass envelope vetoes {:.1} % of the labelled grass, more than the {:.1} % that grass recall {} allows: this camera's grass strays past what {} frames show, and the model will stop on it; label more frames of this camera, of grass as varied as it mows",
                    share * 100.0,
                    (1.0 - args.target_recall) * 100.0,
                    args.target_recall,
                    next.frames - 1
                );
            }
        }
        if next.frames >= 2 && next.grass_recall.1 - next.grass_recall.0 > UNCERTAIN_INTERVAL {
            eprintln!(
                "warning: with {} frames the operating point is uncertain: on this camera's next frames grass recall may be anywhere in {:.3}-{:.3} and obstacle recall in {:.3}-{:.3}; label more frames of it (the interval narrows about as 1/sqrt(frames))",
                next.frames,
                next.grass_recall.0,
                next.grass_recall.1,
                next.obstacle_recall.0,
                next.obstacle_recall.1
            );
        }
        if weak {
            eprintln!(
                "warning: at this threshold the model passes {:.0} % of these frames' obstacle blocks as grass: it does not tell this camera's obstacles from its grass; train a model on this camera's frames (grassd train) before relying on it",
                (1.0 - point.metrics.obstacle_recall) * 100.0
            );
        }
        Ok(())
    }

    /// What [`widen_envelope`] did.
    struct Widened {
        grass: usize,
        outside: usize,
        /// Outside the widened envelope too: the most extreme labelled blocks, left out
        /// ([`crate::vision::envelope::TRIMMED_SHARE`]).
        still_outside: usize,
        /// Whether any range or the joint bound moved (else the model's envelope is kept).
        changed: bool,
        /// Each range or bound that moved, as "name lo->lo'" / "name hi->hi'".
        moved: Vec<String>,
    }

    /// The labelled blocks of one calibration frame as the model scores them before its grass
    /// envelope: feature rows, scores after the neighbour spread, labels.
    struct LabelledFrame {
        rows: Vec<f32>,
        scores: Vec<f32>,
        grass: Vec<bool>,
    }

    impl LabelledFrame {
        fn rows(&self) -> impl Iterator<Item = &[f32]> {
            self.rows.chunks_exact(NUM_FEATURES)
        }

        fn grass_rows(&self) -> impl Iterator<Item = &[f32]> {
            self.rows()
                .zip(&self.grass)
                .filter(|(_, &g)| g)
                .map(|(r, _)| r)
        }
    }

    /// Every labelled block of the calibration frames as [`leave_one_frame_out`] scores it.
    struct HeldOut {
        scores: Vec<f32>,
        grass: Vec<bool>,
        /// End of each frame's blocks.
        frame_ends: Vec<usize>,
    }

    /// Scores, labels and frame ends of every labelled block of `frames` as the calibrated
    /// model scores a frame it was not calibrated on: each frame's blocks checked against the
    /// `envelope` widened to the *other* frames' labelled grass (leave one frame out), as
    /// `grassd train` chooses its threshold on each fold's envelope. Widened to every frame,
    /// the envelope would pass all of their labelled grass, and a threshold chosen on that
    /// would miss the target on the camera's next frames, whose grass strays past what a few
    /// frames showed (by `examples/calibrate_study.py`). With one frame, the envelope is the
    /// model's own.
    fn leave_one_frame_out(
        envelope: &GrassEnvelope,
        frames: &[LabelledFrame],
        model_name: &str,
    ) -> anyhow::Result<HeldOut> {
        let (mut scores, mut grass, mut ends) = (Vec::new(), Vec::new(), Vec::new());
        for (f, frame) in frames.iter().enumerate() {
            let others: Vec<&[f32]> = frames
                .iter()
                .enumerate()
                .filter(|&(o, _)| o != f)
                .flat_map(|(_, o)| o.grass_rows())
                .collect();
            let mut widened = envelope.clone();
            if !others.is_empty() {
                widened
                    .widen_to_rows(&others)
                    .map_err(|e| bad(format!("{model_name}: {e}")))?;
            }
            let checker = widened
                .checker()
                .map_err(|e| bad(format!("{model_name}: {e}")))?;
            for (row, &score) in frame.rows().zip(&frame.scores) {
                scores.push(if checker.contains(row) {
                    score
                } else {
                    f32::NEG_INFINITY
                });
            }
            grass.extend_from_slice(&frame.grass);
            ends.push(grass.len());
        }
        Ok(HeldOut {
            scores,
            grass,
            frame_ends: ends,
        })
    }

    /// Widens a learned model's grass envelope ([`crate::vision::envelope`]) to the labelled
    /// grass blocks of `samples`: grass a person labelled on the new camera is verified.
    /// `None` for a model without an envelope; else what moved, and the frames' labelled
    /// blocks scored as [`leave_one_frame_out`] does, on which the threshold is chosen.
    fn widen_envelope(
        model: &mut Model,
        model_name: &str,
        samples: &[Sample],
    ) -> anyhow::Result<Option<(Widened, HeldOut)>> {
        let Some(envelope) = model.classifier.as_ref().and_then(|c| c.envelope.clone()) else {
            return Ok(None);
        };
        let checker = envelope
            .checker()
            .map_err(|e| bad(format!("{model_name}: {e}")))?;
        // Scored without the envelope: each frame is checked below against the envelope of the
        // other frames.
        let mut bare = model.clone();
        if let Some(c) = bare.classifier.as_mut() {
            c.envelope = None;
        }
        let mut segs: HashMap<(usize, usize), (Segmenter, Segmentation)> = HashMap::new();
        let mut frames = Vec::with_capacity(samples.len());
        let mut progress = Progress::new("grass envelope", samples.len());
        for s in samples {
            let l = load_sample(s)?;
            let key = (l.image.width, l.image.height);
            let (seg, out) = match segs.entry(key) {
                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::hash_map::Entry::Vacant(v) => {
                    let seg = Segmenter::new(&bare, key.0, key.1)
                        .map_err(|err| segmenter_error(err, &s.image, model_name))?;
                    let out = Segmentation::new(seg.grid());
                    v.insert((seg, out))
                }
            };
            seg.segment(l.image.view(), out)
                .with_context(|| format!("segmenting {}", s.image.display()))?;
            let g = seg.grid();
            let lp = seg
                .learned()
                .expect("a model with a classifier runs its learned path");
            let mut frame = LabelledFrame {
                rows: Vec::new(),
                scores: Vec::new(),
                grass: Vec::new(),
            };
            for i in 0..g.len() {
                if let Some(t) = dataset::block_counts(&l.truth, &g, i).is_grass() {
                    let row = &lp.features()[i * NUM_FEATURES..(i + 1) * NUM_FEATURES];
                    frame.rows.extend_from_slice(row);
                    frame.scores.push(lp.scores()[i]);
                    frame.grass.push(t);
                }
            }
            frames.push(frame);
            progress.step();
        }
        let grass: Vec<&[f32]> = frames.iter().flat_map(LabelledFrame::grass_rows).collect();
        let outside_of = |c: &crate::vision::envelope::Checker| {
            grass.iter().filter(|row| !c.contains(row)).count()
        };
        let outside = outside_of(&checker);
        let mut widened = envelope.clone();
        let n = widened
            .widen_to_rows(&grass)
            .map_err(|e| bad(format!("{model_name}: {e}")))?;
        let still_outside = outside_of(
            &widened
                .checker()
                .map_err(|e| bad(format!("{model_name}: {e}")))?,
        );
        let mut moved = Vec::new();
        for (a, b) in envelope.bounds.iter().zip(&widened.bounds) {
            if b.lo < a.lo {
                moved.push(format!("{} lo {:.4}->{:.4}", a.feature, a.lo, b.lo));
            }
            if b.hi > a.hi {
                moved.push(format!("{} hi {:.4}->{:.4}", a.feature, a.hi, b.hi));
            }
        }
        if let (Some(a), Some(b)) = (&envelope.colour_or_texture, &widened.colour_or_texture) {
            if b.lo < a.lo {
                moved.push(format!("colour-or-texture lo {:.4}->{:.4}", a.lo, b.lo));
            }
        }
        // Nothing moved (nothing outside, or only the trimmed extremes): the model keeps its
        // envelope as it was, its block count included.
        let changed = !moved.is_empty();
        if changed {
            if let Some(c) = model.classifier.as_mut() {
                c.envelope = Some(widened);
            }
        }
        let held_out = leave_one_frame_out(&envelope, &frames, model_name)?;
        Ok(Some((
            Widened {
                grass: n,
                outside,
                still_outside,
                moved,
                changed,
            },
            held_out,
        )))
    }

    /// Below this share of obstacles rejected, `calibrate` warns that the model does not work
    /// on the frames it was given.
    const WEAK_OBSTACLE_RECALL: f64 = 0.5;

    /// A grass-recall interval for the next frames wider than this makes `calibrate` warn
    /// that its frames are too few. By `examples/calibrate_study.py` on ycor-dev, whose
    /// frames vary a lot, the interval is on average 0.29-0.41 wide with 5 frames, 0.21-0.26
    /// with 10 and 0.12-0.15 with 20, depending on the camera; so it warns below about 20
    /// frames of ground that varies as much.
    const UNCERTAIN_INTERVAL: f64 = 0.15;

    /// Below this many frames with labelled blocks `calibrate` warns, whatever its interval
    /// says: a few near-identical frames (a mower standing still) give a narrow one.
    const MIN_CALIBRATION_FRAMES: usize = 5;

    /// The frame bootstrap's seed: the same frames give the same interval.
    const FRAME_BOOTSTRAP_SEED: u64 = 0x6772_6173_7364;

    #[cfg(test)]
    mod tests {
        use super::*;
        use crate::vision::classifier::BlockSet;

        #[test]
        fn eval_says_when_a_stored_threshold_lands_off_its_target_and_on_which_side() {
            // Within 1.5 points either way: nothing to say.
            assert_eq!(off_target("trees", 0.950, 0.95), None);
            assert_eq!(off_target("trees", 0.964, 0.95), None);
            assert_eq!(off_target("trees", 0.936, 0.95), None);
            // The default on the 26 grouped test frames: 97.8 % for 95 %.
            let above = off_target("trees + network (m.json)", 0.978, 0.95).unwrap();
            assert!(
                above.contains("trees + network (m.json) keeps 97.8 %")
                    && above.contains("chosen to keep 95.0 %")
                    && above.contains("more obstacle blocks pass as grass")
                    && above.contains("grassd calibrate"),
                "{above}"
            );
            let below = off_target("trees", 0.90, 0.95).unwrap();
            assert!(
                below.contains("keeps 90.0 %") && below.contains("more grass is called obstacle"),
                "{below}"
            );
        }
        use crate::vision::features::FEATURE_NAMES;

        /// A feature row: 0.5 everywhere but `chroma_g`.
        fn row(chroma_g: f32) -> Vec<f32> {
            let mut r = vec![0.5f32; NUM_FEATURES];
            r[FEATURE_NAMES.iter().position(|n| *n == "chroma_g").unwrap()] = chroma_g;
            r
        }

        fn frame(blocks: &[(f32, bool)]) -> LabelledFrame {
            LabelledFrame {
                rows: blocks.iter().flat_map(|&(g, _)| row(g)).collect(),
                scores: vec![1.0; blocks.len()],
                grass: blocks.iter().map(|&(_, t)| t).collect(),
            }
        }

        #[test]
        fn each_calibration_frame_is_checked_against_the_envelope_of_the_other_frames() {
            // The model's grass: chroma_g 0.36..0.40.
            let mut set = BlockSet::default();
            set.add_frame(&[row(0.36), row(0.40)].concat(), 2, 1, [Some(true); 2]);
            let envelope = GrassEnvelope::fit(&set).unwrap();
            // The new camera's frames: A's grass at 0.45, B's at 0.50 and an obstacle at 0.9.
            let frames = [frame(&[(0.45, true)]), frame(&[(0.50, true), (0.9, false)])];
            let h = leave_one_frame_out(&envelope, &frames, "m").unwrap();
            assert_eq!(
                (h.grass, h.frame_ends),
                (vec![true, true, false], vec![1, 3])
            );
            // A, against the envelope widened to B's grass (up to 0.50): inside. B's grass,
            // against the envelope widened to A's (up to 0.45): outside, although the model
            // calibrated on both frames takes it in. The obstacle is outside either way.
            assert_eq!(h.scores, [1.0, f32::NEG_INFINITY, f32::NEG_INFINITY]);
            // One frame alone is checked against the model's own envelope.
            let h = leave_one_frame_out(&envelope, &frames[..1], "m").unwrap();
            assert_eq!(h.scores, [f32::NEG_INFINITY]);
        }
    }
}
