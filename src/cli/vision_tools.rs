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

use crate::cli::BadInput;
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
    /// Folder of masks (<stem>.png or <stem>_mask.png; 255 grass, 0 not, 128 ignore).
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
    /// Identifiers with α at or below this get weight 0 (thesis: 0.75).
    #[arg(long, default_value_t = 0.75)]
    pub min_alpha: f64,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Model file (default: the thesis's built-in 31x31 model).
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
}

#[derive(Debug, clap::Args)]
pub struct SegmentArgs {
    /// Image to segment (PNG or JPEG).
    pub image: PathBuf,
    /// Model file (default: the thesis's built-in 31x31 model).
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    /// Panel PNG to write (input, vote map, mask, overlay).
    #[arg(long, value_name = "PNG", default_value = "segment.png")]
    pub out: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Arguments of the future calibrate tool (issue 7).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub rest: Vec<String>,
}

fn bad(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

fn load_model(path: Option<&Path>) -> anyhow::Result<(Model, String)> {
    match path {
        Some(p) => Ok((Model::load(p)?, p.display().to_string())),
        None => Ok((Model::thesis_default(), "built-in thesis model".to_owned())),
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
    r.map_err(|e| bad(e.to_string()))
}

fn load_sample(s: &Sample) -> anyhow::Result<dataset::Loaded> {
    dataset::load(s).map_err(|e| match e {
        dataset::DatasetError::Frame(f) => anyhow::Error::new(f),
        other => bad(other.to_string()),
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

fn segmenter_error(e: VisionError, image: &Path, model: &str) -> anyhow::Error {
    match e {
        VisionError::BlockTooLarge { .. } => bad(format!(
            "{}: {e} (block size from {model})",
            image.display()
        )),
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
    let samples = discover(&args.data)?;
    let mut base = Model::thesis_default();
    base.block = args.block;
    base.stride = args.block;
    base.edge_threshold = args.edge_threshold;
    base.vote_threshold = args.vote_threshold;
    base.validate()
        .map_err(|r| bad(format!("training options: {r}")))?;
    let train_set: Vec<&Sample> = samples
        .iter()
        .filter(|s| dataset::split_of(&s.name) == Split::Train)
        .collect();
    let mut val_set: Vec<&Sample> = samples
        .iter()
        .filter(|s| dataset::split_of(&s.name) == Split::Validation)
        .collect();
    let test_n = samples.len() - train_set.len() - val_set.len();
    if train_set.is_empty() {
        return Err(bad(format!(
            "{} samples, none in the training split (60 % by frame-name hash); add more frames",
            samples.len()
        )));
    }
    let mut notes = format!(
        "split by frame-name hash: {} train / {} validation / {} test frames",
        train_set.len(),
        val_set.len(),
        test_n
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
    let alphas = alpha.alphas();
    let (weights, cut) = train::normalised_weights(&alphas, args.min_alpha).ok_or_else(|| {
        bad("no identifier is better than chance on the validation split (alpha <= 0.5 for all)")
    })?;
    if cut != args.min_alpha {
        eprintln!(
            "grassd: warning: no identifier has alpha > {}; kept those with alpha > {cut}",
            args.min_alpha
        );
        notes += &format!("; no alpha > {}, kept alpha > {cut}", args.min_alpha);
    }
    if skipped_small > 0 {
        notes += &format!("; {skipped_small} training images smaller than the block skipped");
    }
    model.weights = crate::vision::model::Weights::from_array(weights);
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
    Ok(())
}

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let (model, model_name) = load_model(args.model.as_deref())?;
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
    let mut progress = Progress::new("eval", samples.len());
    for s in &samples {
        let l = load_sample(s)?;
        let seg = segs.get(&l.image, &s.image)?;
        seg.compute_stats(l.image.view())?;
        let grid = seg.grid();
        report.add_frame(&model, &grid, seg.stats(), &l.truth);
        progress.step();
    }
    println!(
        "model: {model_name} (split {}, {} frames)",
        args.split,
        samples.len()
    );
    println!("{}", report.table2(&model));
    println!("{}", report.table5());
    if let Some(p) = &args.json {
        let mut j = report.to_json(&model);
        j["model"] = serde_json::json!(model_name);
        j["split"] = serde_json::json!(args.split);
        let text = serde_json::to_string_pretty(&j)? + "\n";
        std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for p in plot::write_all(dir, model.block, &report.points)? {
            println!("plot: {}", p.display());
        }
    }
    Ok(())
}

pub fn segment(args: SegmentArgs) -> anyhow::Result<()> {
    let (model, model_name) = load_model(args.model.as_deref())?;
    let img = crate::frame::load_rgb(&args.image)?;
    let mut seg = Segmenter::new(&model, img.width, img.height)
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
        model.vote_threshold,
        panel.width,
        panel.height,
        args.out.display()
    );
    Ok(())
}

pub fn calibrate(_args: CalibrateArgs) -> anyhow::Result<()> {
    Err(bad(
        "grassd calibrate is not implemented in this issue (issue 7 owns it); \
         use `grassd train` to fit a model to a camera's labelled frames",
    ))
}
