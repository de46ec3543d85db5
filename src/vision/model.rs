//! The grass model file: a versioned JSON document with everything the classifier needs
//! (block size, stride, edge threshold, per-statistic mean/σ/k, weights, vote threshold) and
//! where it came from (dataset, command, date).
//!
//! JSON because the CLI already writes JSON reports and the file is machine-written; the
//! `format` + `version` pair is checked before the body is parsed, so an old or foreign file is
//! reported as such instead of as a confusing missing-field error. Every load validates the
//! values (finite, positive σ, block ≥ 3, …) so nothing downstream needs to.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::stats::Identifier;

/// Value of the `format` key of every model file.
pub const MODEL_FORMAT: &str = "grassd-vision-model";
/// The model file version this build reads and writes.
pub const MODEL_VERSION: u32 = 1;

/// A model file could not be read, parsed or used: names the file and the reason.
///
/// The reason is part of the message (not a `#[source]`), so `{:#}` prints it once.
#[derive(Debug, thiserror::Error)]
#[error("model file {}: {kind}", path.display())]
pub struct ModelError {
    pub path: PathBuf,
    pub kind: ModelErrorKind,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelErrorKind {
    #[error("cannot read: {0}")]
    Read(std::io::Error),
    #[error("cannot write: {0}")]
    Write(std::io::Error),
    #[error("not valid JSON: {0}")]
    Parse(String),
    #[error("a value has the wrong type or shape: {0}")]
    Shape(String),
    #[error("not a grassd vision model (format is {found:?}, expected {MODEL_FORMAT:?})")]
    Format { found: String },
    #[error("unsupported model version {found} (this grassd reads version {MODEL_VERSION})")]
    Version { found: String },
    #[error("invalid value: {0}")]
    Invalid(String),
}

impl ModelError {
    fn new(path: &Path, kind: ModelErrorKind) -> Self {
        Self {
            path: path.to_owned(),
            kind,
        }
    }
}

/// A statistic's grass model: accepted when `|x − mean| <= k·σ`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Gauss {
    pub mean: f64,
    pub sigma: f64,
    pub k: f64,
}

impl Gauss {
    pub const fn new(mean: f64, sigma: f64) -> Self {
        Self {
            mean,
            sigma,
            k: 3.0,
        }
    }

    pub fn accepts(&self, x: f64) -> bool {
        (x - self.mean).abs() <= self.k * self.sigma
    }
}

/// The hue identifier: pixel within `k·σ` of `mean` (degrees), block grass when more than
/// `min_fraction` of its pixels are.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HueModel {
    pub mean: f64,
    pub sigma: f64,
    pub k: f64,
    pub min_fraction: f64,
}

/// The texture statistics' grass models (Table 1 rows).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TextureModel {
    pub var_h: Gauss,
    pub var_v: Gauss,
    pub area_h: Gauss,
    pub area_v: Gauss,
    pub centroid_x: Gauss,
    pub centroid_y: Gauss,
    pub mean_h: Gauss,
    pub mean_v: Gauss,
}

/// Normalised vote weights α per identifier (Table 4).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    pub hue: f64,
    pub var_h: f64,
    pub var_v: f64,
    pub area_h: f64,
    pub area_v: f64,
    pub centroid: f64,
    pub mean_h: f64,
    pub mean_v: f64,
}

impl Weights {
    /// In [`Identifier::ALL`] order.
    pub fn as_array(&self) -> [f64; 8] {
        [
            self.hue,
            self.var_h,
            self.var_v,
            self.area_h,
            self.area_v,
            self.centroid,
            self.mean_h,
            self.mean_v,
        ]
    }

    pub fn from_array(a: [f64; 8]) -> Self {
        Self {
            hue: a[0],
            var_h: a[1],
            var_v: a[2],
            area_h: a[3],
            area_v: a[4],
            centroid: a[5],
            mean_h: a[6],
            mean_v: a[7],
        }
    }

    pub fn get(&self, id: Identifier) -> f64 {
        self.as_array()[id.index()]
    }
}

/// Where a model came from.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub dataset: String,
    pub command: String,
    pub date: String,
    #[serde(default)]
    pub notes: String,
}

/// The grass classifier's parameters (see the module docs of [`crate::vision`] for meanings).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Model {
    pub format: String,
    pub version: u32,
    /// Block side in pixels.
    pub block: usize,
    /// Distance between block origins (= block: non-overlapping, as the thesis).
    pub stride: usize,
    /// Binary texture threshold on `|Prewitt(I)|`, intensity units (thesis: 21).
    pub edge_threshold: f64,
    /// `max−min` of R,G,B at or below which a pixel is grey (undefined hue). 0 = exact grey.
    pub grey_tolerance: u8,
    pub hue: HueModel,
    pub texture: TextureModel,
    pub weights: Weights,
    /// Block is grass when its vote is strictly above this (0.5; 0.75 stricter).
    pub vote_threshold: f64,
    pub provenance: Provenance,
    /// Optional learned block classifier (issue 7). When present, the Segmenter classifies
    /// blocks with it instead of the thesis vote; absent in thesis models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub classifier: Option<super::classifier::BlockClassifier>,
}

/// Fails at the first object key that appears twice in one object, naming it and its line
/// and column (the text is valid JSON: [`Model::from_json_str`] parsed it first).
fn no_duplicate_keys(text: &str) -> Result<(), String> {
    use serde::de::{DeserializeSeed, Error, MapAccess, SeqAccess, Visitor};

    struct Walk;
    impl<'de> DeserializeSeed<'de> for Walk {
        type Value = ();
        fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
            d.deserialize_any(Walk)
        }
    }
    impl<'de> Visitor<'de> for Walk {
        type Value = ();
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("any JSON value")
        }
        fn visit_bool<E>(self, _: bool) -> Result<(), E> {
            Ok(())
        }
        fn visit_i64<E>(self, _: i64) -> Result<(), E> {
            Ok(())
        }
        fn visit_u64<E>(self, _: u64) -> Result<(), E> {
            Ok(())
        }
        fn visit_f64<E>(self, _: f64) -> Result<(), E> {
            Ok(())
        }
        fn visit_str<E>(self, _: &str) -> Result<(), E> {
            Ok(())
        }
        fn visit_unit<E>(self) -> Result<(), E> {
            Ok(())
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
            while seq.next_element_seed(Walk)?.is_some() {}
            Ok(())
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
            let mut seen = std::collections::HashSet::new();
            while let Some(key) = map.next_key::<String>()? {
                if !seen.insert(key.clone()) {
                    return Err(A::Error::custom(format!(
                        "key {key:?} appears twice in one object"
                    )));
                }
                map.next_value_seed(Walk)?;
            }
            Ok(())
        }
    }
    let mut d = serde_json::Deserializer::from_str(text);
    Walk.deserialize(&mut d).map_err(|e| e.to_string())
}

/// Which top-level key of a model file holds the value serde refused (its message names the
/// value, not where it is): each key is tried alone in the built-in thesis model.
fn locate_shape_error(value: &serde_json::Value) -> Option<String> {
    let template = serde_json::to_value(Model::thesis_default()).ok()?;
    for (key, v) in value.as_object()? {
        let mut t = template.clone();
        t.as_object_mut()?.insert(key.clone(), v.clone());
        if let Err(e) = serde_json::from_value::<Model>(t) {
            return Some(format!("in `{key}`: {e}"));
        }
    }
    None
}

/// The name that stands for [`Model::thesis_default`] wherever a model file is asked for (a
/// config's `model` key, `--model`).
pub const BUILTIN_THESIS: &str = "builtin:thesis";

impl Model {
    /// The thesis's 31x31 illuminated-grass model: hue 180.04 / 30.08 (eq. 16–17), Table 1
    /// texture statistics, Table 4 weights (mean-texture identifiers weighted 0), threshold 0.5.
    pub fn thesis_default() -> Model {
        Model {
            format: MODEL_FORMAT.to_owned(),
            version: MODEL_VERSION,
            block: 31,
            stride: 31,
            edge_threshold: 21.0,
            grey_tolerance: 0,
            hue: HueModel {
                mean: 180.04,
                sigma: 30.08,
                k: 2.0,
                min_fraction: 0.5,
            },
            texture: TextureModel {
                var_h: Gauss::new(0.231, 0.010),
                var_v: Gauss::new(0.225, 0.014),
                area_h: Gauss::new(350.590, 31.976),
                area_v: Gauss::new(332.810, 39.559),
                centroid_x: Gauss::new(15.368, 0.606),
                centroid_y: Gauss::new(15.015, 0.599),
                mean_h: Gauss::new(-0.922, 5.053),
                mean_v: Gauss::new(-10.169, 3.288),
            },
            weights: Weights {
                hue: 0.1458,
                var_h: 0.1771,
                var_v: 0.1677,
                area_h: 0.1708,
                area_v: 0.1708,
                centroid: 0.1677,
                mean_h: 0.0,
                mean_v: 0.0,
            },
            vote_threshold: 0.5,
            provenance: Provenance {
                dataset: "thesis Table 1 (31x31 illuminated grass, n=40), eq. 16-17, Table 4"
                    .to_owned(),
                command: "grassd::vision::Model::thesis_default()".to_owned(),
                date: "2010".to_owned(),
                notes: "values typed from shared/seed/thesis.txt".to_owned(),
            },
            classifier: None,
        }
    }

    pub fn block(&self) -> usize {
        self.block
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    /// The threshold a mask message states for this model's votes (`grass` is
    /// `votes > threshold`, 0–1 here): the thesis vote's `vote_threshold`; for a learned
    /// classifier, whose vote 0.5 is its operating point whatever `vote_threshold` says, 0.5.
    /// Rounded to the message's 0–255 scale it errs towards "not grass" for both.
    pub fn published_vote_threshold(&self) -> f64 {
        if self.classifier.is_some() {
            0.5
        } else {
            self.vote_threshold
        }
    }

    /// The weights in [`Identifier::ALL`] order.
    pub fn weight_array(&self) -> [f64; 8] {
        self.weights.as_array()
    }

    /// `floor(3·edge_threshold)`: the binary threshold on `|Prewitt(R+G+B)|`.
    pub fn edge_threshold_sum(&self) -> i32 {
        (3.0 * self.edge_threshold).floor() as i32
    }

    /// [`Model::load`], or the built-in model a `builtin:` name stands for
    /// ([`BUILTIN_THESIS`]): what every `model` key and `--model` takes.
    ///
    /// # Errors
    /// As [`Model::load`]; an unknown `builtin:` name is [`ModelErrorKind::Invalid`] naming
    /// the built-in ones.
    pub fn load_named(name: &Path) -> Result<Model, ModelError> {
        match name.to_str() {
            Some(BUILTIN_THESIS) => Ok(Model::thesis_default()),
            Some(n) if n.starts_with("builtin:") => Err(ModelError::new(
                name,
                ModelErrorKind::Invalid(format!(
                    "no built-in model is called {n:?} (built in: {BUILTIN_THESIS:?})"
                )),
            )),
            _ => Model::load(name),
        }
    }

    /// Reads and validates a model file.
    ///
    /// # Errors
    /// [`ModelError`] naming the file: missing/unreadable, not JSON, not a grassd model, wrong
    /// version, or invalid values.
    pub fn load(path: &Path) -> Result<Model, ModelError> {
        let text = crate::frame::read_input_text(path, crate::frame::MAX_DATA_FILE)
            .map_err(|e| ModelError::new(path, ModelErrorKind::Read(e)))?;
        Self::from_json_str(&text).map_err(|kind| ModelError::new(path, kind))
    }

    /// Parses and validates a model from JSON text.
    pub fn from_json_str(text: &str) -> Result<Model, ModelErrorKind> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| ModelErrorKind::Parse(e.to_string()))?;
        // serde_json keeps the last of two equal keys without a word (`"block": 31, "block":
        // 62` ran with 62); a hand-edited model must not be read other than it reads.
        no_duplicate_keys(text).map_err(ModelErrorKind::Shape)?;
        let obj = value
            .as_object()
            .ok_or_else(|| ModelErrorKind::Parse("top level is not a JSON object".to_owned()))?;
        match obj.get("format").and_then(|f| f.as_str()) {
            Some(MODEL_FORMAT) => {}
            Some(other) => {
                return Err(ModelErrorKind::Format {
                    found: other.to_owned(),
                })
            }
            None => {
                return Err(ModelErrorKind::Format {
                    found: "<missing>".to_owned(),
                })
            }
        }
        match obj.get("version") {
            Some(v) if v.as_u64() == Some(MODEL_VERSION as u64) => {}
            Some(v) => {
                return Err(ModelErrorKind::Version {
                    found: v.to_string(),
                })
            }
            None => {
                return Err(ModelErrorKind::Version {
                    found: "<missing>".to_owned(),
                })
            }
        }
        let model: Model = match serde_json::from_value(value.clone()) {
            Ok(m) => m,
            Err(e) => {
                return Err(ModelErrorKind::Shape(
                    locate_shape_error(&value).unwrap_or_else(|| e.to_string()),
                ))
            }
        };
        model.validate().map_err(ModelErrorKind::Invalid)?;
        Ok(model)
    }

    /// The model as pretty JSON.
    pub fn to_json_string(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// Writes the model file.
    ///
    /// # Errors
    /// [`ModelError`] naming the file when the model is invalid or the file cannot be written.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.validate()
            .map_err(|r| ModelError::new(path, ModelErrorKind::Invalid(r)))?;
        crate::frame::write_atomically(path, self.to_json_string().as_bytes())
            .map_err(|e| ModelError::new(path, ModelErrorKind::Write(e)))
    }

    /// Checks every value; the reason names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != MODEL_FORMAT {
            return Err(format!("format must be {MODEL_FORMAT:?}"));
        }
        if self.version != MODEL_VERSION {
            return Err(format!("version must be {MODEL_VERSION}"));
        }
        if !(3..=1024).contains(&self.block) {
            return Err(format!("block = {} (must be 3..=1024)", self.block));
        }
        if self.stride == 0 || self.stride > 4096 {
            return Err(format!("stride = {} (must be 1..=4096)", self.stride));
        }
        if !(self.edge_threshold.is_finite() && (0.0..=2000.0).contains(&self.edge_threshold)) {
            return Err(format!(
                "edge_threshold = {} (must be a number in 0..=2000)",
                self.edge_threshold
            ));
        }
        let h = &self.hue;
        for (key, v) in [("hue.mean", h.mean), ("hue.sigma", h.sigma), ("hue.k", h.k)] {
            if !v.is_finite() {
                return Err(format!("{key} = {v} (must be finite)"));
            }
        }
        if !(0.0..360.0).contains(&h.mean) {
            return Err(format!("hue.mean = {} (must be in [0, 360))", h.mean));
        }
        if h.sigma < 0.0 || h.k < 0.0 {
            return Err("hue.sigma and hue.k must not be negative".to_owned());
        }
        if !(h.min_fraction.is_finite() && (0.0..=1.0).contains(&h.min_fraction)) {
            return Err(format!(
                "hue.min_fraction = {} (must be in 0..=1)",
                h.min_fraction
            ));
        }
        let t = &self.texture;
        for (key, g) in [
            ("var_h", t.var_h),
            ("var_v", t.var_v),
            ("area_h", t.area_h),
            ("area_v", t.area_v),
            ("centroid_x", t.centroid_x),
            ("centroid_y", t.centroid_y),
            ("mean_h", t.mean_h),
            ("mean_v", t.mean_v),
        ] {
            if !(g.mean.is_finite() && g.sigma.is_finite() && g.k.is_finite()) {
                return Err(format!("texture.{key} has a non-finite value"));
            }
            if g.sigma < 0.0 || g.k < 0.0 {
                return Err(format!("texture.{key}: sigma and k must not be negative"));
            }
        }
        let w = self.weights.as_array();
        for (id, v) in Identifier::ALL.iter().zip(w) {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "weights.{} = {v} (must be a non-negative number)",
                    id.name()
                ));
            }
        }
        // Eq. 15 normalises the weights, so the vote is a share in 0..=1 and so is its threshold.
        let sum = w.iter().sum::<f64>();
        if (sum - 1.0).abs() > 0.01 {
            return Err(format!("weights sum to {sum} (they must sum to 1, eq. 15)"));
        }
        if let Some(c) = &self.classifier {
            c.validate()?;
            if c.features.subsample > self.block {
                return Err(format!(
                    "classifier.features.subsample = {} is larger than the block ({})",
                    c.features.subsample, self.block
                ));
            }
        }
        if !(self.vote_threshold.is_finite() && (0.0..=1.0).contains(&self.vote_threshold)) {
            return Err(format!(
                "vote_threshold = {} (must be in 0..=1)",
                self.vote_threshold
            ));
        }
        Ok(())
    }
}
