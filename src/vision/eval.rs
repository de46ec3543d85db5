//! Block-level scoring of a model against labelled frames, the way the thesis counts
//! (Tables 2 and 5) plus the figures that matter for a mower: grass recall, obstacle recall,
//! balanced accuracy, eq. 14's α (Table 3) and grass IoU, per identifier and for the combined
//! vote. The thesis's rows are illuminated grass, shaded grass, artificial obstacles and
//! flowers, 40 pure single-surface neighbourhoods each; the datasets label grass and not
//! grass only, and every block is scored, so the rows here are two: grass and obstacles.
//!
//! Ground truth per block follows DESIGN.md: grass when at least 50 % of its non-ignored pixels
//! are grass; blocks more than half ignored are skipped ([`super::dataset::BlockCounts`]).
//! The report is plain counts, so frames can be added one at a time and nothing but the
//! scatter points (for `--plots`) grows with the data.

use serde_json::{json, Value};

use super::dataset::{self, Truth};
use super::model::Model;
use super::stats::{self, BlockStats, Features, Identifier};
use super::BlockGrid;

/// Confusion counts with grass as the positive class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Confusion {
    pub tp: u64,
    pub fn_: u64,
    pub fp: u64,
    pub tn: u64,
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        a as f64 / b as f64
    }
}

impl Confusion {
    pub fn add(&mut self, truth_grass: bool, said_grass: bool) {
        match (truth_grass, said_grass) {
            (true, true) => self.tp += 1,
            (true, false) => self.fn_ += 1,
            (false, true) => self.fp += 1,
            (false, false) => self.tn += 1,
        }
    }
    pub fn grass(&self) -> u64 {
        self.tp + self.fn_
    }
    pub fn obstacles(&self) -> u64 {
        self.tn + self.fp
    }
    pub fn grass_recall(&self) -> f64 {
        ratio(self.tp, self.grass())
    }
    pub fn obstacle_recall(&self) -> f64 {
        ratio(self.tn, self.obstacles())
    }
    /// Mean of the two recalls.
    pub fn balanced_accuracy(&self) -> f64 {
        (self.grass_recall() + self.obstacle_recall()) / 2.0
    }
    /// Eq. 14's α: the share of samples identified correctly when there are two grass samples
    /// (the thesis's 40 illuminated and 40 shaded) to each obstacle sample (its 40 artificial
    /// obstacles), i.e. `(2·grass recall + obstacle recall) / 3`. The recalls, not the counts,
    /// so the block counts of a training set do not change the weighting.
    pub fn eq14_alpha(&self) -> f64 {
        (2.0 * self.grass_recall() + self.obstacle_recall()) / 3.0
    }
    pub fn grass_iou(&self) -> f64 {
        ratio(self.tp, self.tp + self.fn_ + self.fp)
    }
    pub fn to_json(&self) -> Value {
        let f = |x: f64| if x.is_finite() { json!(x) } else { Value::Null };
        json!({
            "grass_recall": f(self.grass_recall()),
            "obstacle_recall": f(self.obstacle_recall()),
            "balanced_accuracy": f(self.balanced_accuracy()),
            "alpha_eq14": f(self.eq14_alpha()),
            "grass_iou": f(self.grass_iou()),
            "tp": self.tp, "fn": self.fn_, "fp": self.fp, "tn": self.tn,
        })
    }
}

/// One scored block's features and truth (for scatter plots).
#[derive(Clone, Copy, Debug)]
pub struct Point {
    pub grass: bool,
    pub features: Features,
}

/// Counts over every scored block.
#[derive(Clone, Debug, Default)]
pub struct Report {
    pub frames: usize,
    pub blocks: u64,
    pub skipped: u64,
    pub identifiers: [Confusion; 8],
    /// At the model's vote threshold.
    pub combined: Confusion,
    /// At the thesis's two thresholds (Table 5 columns).
    pub at_50: Confusion,
    pub at_75: Confusion,
    pub vote_threshold: f64,
    /// Features of scored blocks, kept only when `keep_points` is set.
    pub points: Vec<Point>,
    pub keep_points: bool,
}

impl Report {
    pub fn new(model: &Model, keep_points: bool) -> Self {
        Self {
            vote_threshold: model.vote_threshold,
            keep_points,
            ..Default::default()
        }
    }

    /// Scores one frame's block sums against its truth.
    pub fn add_frame(
        &mut self,
        model: &Model,
        grid: &BlockGrid,
        sums: &[BlockStats],
        truth: &Truth,
    ) {
        self.frames += 1;
        let n = grid.block_area();
        let weights = model.weight_array();
        for (i, s) in sums.iter().enumerate() {
            let Some(truth_grass) = dataset::block_counts(truth, grid, i).is_grass() else {
                self.skipped += 1;
                continue;
            };
            self.blocks += 1;
            let d = stats::decisions(model, s, n);
            for (c, said) in self.identifiers.iter_mut().zip(d) {
                c.add(truth_grass, said);
            }
            let v = stats::vote(&weights, &d);
            self.combined.add(truth_grass, v > model.vote_threshold);
            self.at_50.add(truth_grass, v > 0.5);
            self.at_75.add(truth_grass, v > 0.75);
            if self.keep_points {
                self.points.push(Point {
                    grass: truth_grass,
                    features: Features::from_stats(s, n),
                });
            }
        }
    }

    /// The report as JSON: `{"blocks": N, "combined": {...}, "identifiers": {NAME: {...}}, ...}`.
    pub fn to_json(&self, model: &Model) -> Value {
        let mut ids = serde_json::Map::new();
        for id in Identifier::ALL {
            let mut v = self.identifiers[id.index()].to_json();
            v["weight"] = json!(model.weights.get(id));
            ids.insert(id.name().to_owned(), v);
        }
        let mut combined = self.combined.to_json();
        combined["vote_threshold"] = json!(self.vote_threshold);
        json!({
            "blocks": self.blocks,
            "frames": self.frames,
            "skipped_blocks": self.skipped,
            "block_size": model.block,
            "combined": combined,
            "combined_vote_50": self.at_50.to_json(),
            "combined_vote_75": self.at_75.to_json(),
            "identifiers": Value::Object(ids),
        })
    }

    /// Table 2's layout: correctly identified blocks per identifier and class, then the
    /// per-identifier block metrics.
    pub fn table2(&self, model: &Model) -> String {
        let mut s = String::new();
        let b = model.block;
        s += &format!(
            "Table 2 layout: correctly identified {b}x{b} blocks per identifier ({} blocks, {} frames)\n",
            self.blocks, self.frames
        );
        s += &format!("{:<20}", "Measurement");
        for id in Identifier::ALL {
            s += &format!("{:>15}", id.label());
        }
        s += "\n";
        let g = self.identifiers[0].grass();
        let o = self.identifiers[0].obstacles();
        s += &format!("{:<20}", format!("Grass (n={g})"));
        for c in &self.identifiers {
            s += &format!("{:>15}", format!("{} {}", c.tp, percent(c.grass_recall())));
        }
        s += "\n";
        s += &format!("{:<20}", format!("Obstacles (n={o})"));
        for c in &self.identifiers {
            s += &format!(
                "{:>15}",
                format!("{} {}", c.tn, percent(c.obstacle_recall()))
            );
        }
        s += "\n\n";
        s += &format!(
            "{:<12}{:>8}{:>9}{:>9}{:>9}{:>9}{:>12}{:>14}{:>10}{:>10}{:>10}\n",
            "identifier",
            "weight",
            "TP",
            "FN",
            "FP",
            "TN",
            "grass_rec",
            "obstacle_rec",
            "bal_acc",
            "alpha",
            "IoU"
        );
        let row = |name: &str, w: String, c: &Confusion| {
            format!(
                "{:<12}{:>8}{:>9}{:>9}{:>9}{:>9}{:>12}{:>14}{:>10}{:>10}{:>10}\n",
                name,
                w,
                c.tp,
                c.fn_,
                c.fp,
                c.tn,
                fixed4(c.grass_recall()),
                fixed4(c.obstacle_recall()),
                fixed4(c.balanced_accuracy()),
                fixed4(c.eq14_alpha()),
                fixed4(c.grass_iou())
            )
        };
        for id in Identifier::ALL {
            s += &row(
                id.name(),
                format!("{:.4}", model.weights.get(id)),
                &self.identifiers[id.index()],
            );
        }
        s += &row(
            "combined",
            format!(">{}", self.vote_threshold),
            &self.combined,
        );
        s
    }

    /// Table 5's layout: the combined vote at thresholds 0.5 and 0.75.
    pub fn table5(&self) -> String {
        let mut s = String::new();
        s += "Table 5 layout: correctly identified blocks, combined measurement\n";
        s += &format!(
            "{:<20}{:>28}{:>28}\n",
            "Measurement", "Combined (50% voting)", "Combined (75% voting)"
        );
        let cell = |n: u64, r: f64| format!("{n} ({})", percent(r));
        s += &format!(
            "{:<20}{:>28}{:>28}\n",
            format!("Grass (n={})", self.at_50.grass()),
            cell(self.at_50.tp, self.at_50.grass_recall()),
            cell(self.at_75.tp, self.at_75.grass_recall())
        );
        s += &format!(
            "{:<20}{:>28}{:>28}\n",
            format!("Obstacles (n={})", self.at_50.obstacles()),
            cell(self.at_50.tn, self.at_50.obstacle_recall()),
            cell(self.at_75.tn, self.at_75.obstacle_recall())
        );
        s += &format!(
            "{:<20}{:>28}{:>28}\n",
            "Balanced accuracy",
            fixed4(self.at_50.balanced_accuracy()),
            fixed4(self.at_75.balanced_accuracy())
        );
        s += &format!(
            "{:<20}{:>28}{:>28}\n",
            "Grass IoU",
            fixed4(self.at_50.grass_iou()),
            fixed4(self.at_75.grass_iou())
        );
        s
    }
}

/// A ratio to 4 places, or "n/a" when undefined (NaN: a class with no blocks).
fn fixed4(r: f64) -> String {
    if r.is_nan() {
        "n/a".to_owned()
    } else {
        format!("{r:.4}")
    }
}

/// A ratio as a percentage, or "n/a" when undefined.
fn percent(r: f64) -> String {
    if r.is_nan() {
        "n/a".to_owned()
    } else {
        format!("{:.1}%", 100.0 * r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metrics_follow_their_definitions() {
        let c = Confusion {
            tp: 8,
            fn_: 2,
            fp: 1,
            tn: 3,
        };
        assert_eq!(c.grass_recall(), 0.8);
        assert_eq!(c.obstacle_recall(), 0.75);
        assert_eq!(c.balanced_accuracy(), 0.775);
        assert!((c.eq14_alpha() - (2.0 * 0.8 + 0.75) / 3.0).abs() < 1e-15);
        // A class with no blocks has no recall, printed as such rather than as NaN%.
        let no_grass = Confusion {
            tp: 0,
            fn_: 0,
            fp: 1,
            tn: 3,
        };
        assert!(no_grass.grass_recall().is_nan());
        assert_eq!(
            (
                percent(no_grass.grass_recall()),
                fixed4(no_grass.grass_recall())
            ),
            ("n/a".to_owned(), "n/a".to_owned())
        );
        assert_eq!(
            (percent(0.75), fixed4(0.775)),
            ("75.0%".to_owned(), "0.7750".to_owned())
        );
        assert_eq!(c.grass_iou(), 8.0 / 11.0);
    }

    #[test]
    fn an_all_grass_frame_scores_identifiers_by_their_decisions() {
        let m = Model::thesis_default();
        let grid = BlockGrid::new(62, 31, 31, 31).unwrap();
        // Block 0: a block that looks like Table 1 grass by area; block 1: empty texture.
        let grassy = BlockStats {
            hue_grass: 900,
            area_h: 350,
            area_v: 333,
            sum_gx: 0,
            sum_gy: -29_000,
            m00: 600,
            m10: 600 * 15 + 221,
            m01: 600 * 15,
        };
        let sums = [grassy, BlockStats::default()];
        let mut r = Report::new(&m, false);
        r.add_frame(&m, &grid, &sums, &Truth::Whole { grass: true });
        assert_eq!(r.blocks, 2);
        assert_eq!(r.identifiers[Identifier::AreaH.index()].tp, 1);
        assert_eq!(r.identifiers[Identifier::AreaH.index()].fn_, 1);
        assert_eq!(r.combined.tp, 1);
        let j = r.to_json(&m);
        assert_eq!(j["blocks"], 2);
        assert_eq!(j["combined"]["grass_recall"], 0.5);
        assert!(j["identifiers"]["hue"]["grass_iou"].is_number());
    }
}
