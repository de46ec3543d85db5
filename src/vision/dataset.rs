//! Labelled data for training and scoring, in the three layouts the tools accept:
//! (a) a folder of frame folders, each with `rgb.jpg`|`rgb.png` and `grass_mask.png`
//! (255 grass, 0 not grass, 128 ignore; the layout of `shared/datasets/ycor-dev/train`);
//! (b) an image folder and a mask folder paired by file stem;
//! (c) one folder per class of single-surface patches (the thesis's protocol): a folder whose
//! name starts with `grass` holds grass, any other folder an obstacle class.
//!
//! Discovery only lists files (sorted, so runs are reproducible); pixels are read one sample at
//! a time by [`load`], so a dataset never has to fit in memory. The train / validation / test
//! split is by frame (never by block, so neighbouring blocks of one frame cannot land on both
//! sides) and deterministic: a hash of the frame's name, independent of which other frames
//! exist.

use std::path::{Path, PathBuf};

use super::BlockGrid;
use crate::frame::{self, FrameError, GrayImage, RgbImage};

/// Why a dataset could not be used; always names the file or folder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    #[error("{}: cannot list folder", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: no labelled samples found (expected {expected})", path.display())]
    Empty { path: PathBuf, expected: String },
    #[error("{}: mask is {mask_width}x{mask_height} but its image {} is {width}x{height}", mask.display(), image.display())]
    MaskSize {
        mask: PathBuf,
        image: PathBuf,
        mask_width: usize,
        mask_height: usize,
        width: usize,
        height: usize,
    },
    #[error("{}: frame folder has no mask {}", image.display(), mask.display())]
    FrameWithoutMask { image: PathBuf, mask: PathBuf },
    #[error("{}: frame folder has no image file (rgb.jpg, rgb.png or rgb.jpeg) for its mask", dir.display())]
    FrameWithoutImage { dir: PathBuf },
    #[error("{}: frame folder has more than one image ({found}): keep one", dir.display())]
    FrameWithTwoImages { dir: PathBuf, found: String },
    #[error("{}: image has no mask {} in the mask folder", image.display(), expected.display())]
    MissingMask { image: PathBuf, expected: PathBuf },
    #[error("{}: a frame folder (an rgb image and grass_mask.png), read as a class folder of patches: use --layout frames (or auto)", dir.display())]
    FrameAsPatches { dir: PathBuf },
    /// Two files where one is expected: one would be used, or both count, unnoticed.
    #[error("{} and {}: {what}: keep one", first.display(), second.display())]
    Ambiguous {
        first: PathBuf,
        second: PathBuf,
        what: &'static str,
    },
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// Which layout a `--data` folder uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Decide from the folder's contents.
    Auto,
    Frames,
    Patches,
}

/// How a sample is labelled.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Label {
    /// A per-pixel mask file (255 grass, 0 not, 128 ignore).
    Mask(PathBuf),
    /// The whole patch is one surface.
    Class { name: String, grass: bool },
}

/// One labelled image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sample {
    /// Frame identity used for the split (frame folder name, image stem, or `class/stem`).
    pub name: String,
    pub image: PathBuf,
    pub label: Label,
}

/// Per-pixel truth of a loaded sample.
#[derive(Clone, Debug)]
pub enum Truth {
    Mask(GrayImage),
    Whole { grass: bool },
}

/// A sample's pixels.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub image: RgbImage,
    pub truth: Truth,
}

/// Which part of the data a frame belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Validation,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "val",
            Split::Test => "test",
        }
    }
}

/// Percent of frames in the training and validation parts (the rest is test).
pub const TRAIN_PERCENT: u64 = 60;
pub const VALIDATION_PERCENT: u64 = 20;

/// The split of a frame: FNV-1a 64 of its name, mod 100: `< 60` train, `< 80` validation,
/// else test.
pub fn split_of(name: &str) -> Split {
    match crate::fnv1a64(name.bytes()) % 100 {
        x if x < TRAIN_PERCENT => Split::Train,
        x if x < TRAIN_PERCENT + VALIDATION_PERCENT => Split::Validation,
        _ => Split::Test,
    }
}

fn list_dir(path: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let rd = std::fs::read_dir(path).map_err(|source| DatasetError::List {
        path: path.to_owned(),
        source,
    })?;
    let mut v = Vec::new();
    for e in rd {
        let e = e.map_err(|source| DatasetError::List {
            path: path.to_owned(),
            source,
        })?;
        v.push(e.path());
    }
    v.sort();
    Ok(v)
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("png" | "jpg" | "jpeg")
    )
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

const FRAME_IMAGES: [&str; 3] = ["rgb.jpg", "rgb.png", "rgb.jpeg"];

/// The image of a frame folder: `Ok(None)` when the folder has none (not a frame folder,
/// unless it has a mask); an error when it has more than one, or a mask and no image file, so
/// that no frame vanishes from the figures unnoticed.
fn frame_image(dir: &Path) -> Result<Option<PathBuf>, DatasetError> {
    let present: Vec<&str> = FRAME_IMAGES
        .into_iter()
        .filter(|n| dir.join(n).exists())
        .collect();
    match present.as_slice() {
        [] if dir.join("grass_mask.png").exists() => Err(DatasetError::FrameWithoutImage {
            dir: dir.to_owned(),
        }),
        [] => Ok(None),
        [one] if dir.join(one).is_file() => Ok(Some(dir.join(one))),
        [_] => Err(DatasetError::FrameWithoutImage {
            dir: dir.to_owned(),
        }),
        several => Err(DatasetError::FrameWithTwoImages {
            dir: dir.to_owned(),
            found: several.join(", "),
        }),
    }
}

/// Lists the samples of a `--data` folder in layout (a) or (c).
///
/// # Errors
/// [`DatasetError`] when the folder cannot be listed or holds no samples.
pub fn discover(dir: &Path, layout: Layout) -> Result<Vec<Sample>, DatasetError> {
    let entries = list_dir(dir)?;
    let subdirs: Vec<&PathBuf> = entries.iter().filter(|p| p.is_dir()).collect();
    let layout = match layout {
        Layout::Auto => {
            if subdirs.iter().any(|d| !matches!(frame_image(d), Ok(None))) {
                Layout::Frames
            } else {
                Layout::Patches
            }
        }
        l => l,
    };
    let mut out = Vec::new();
    match layout {
        Layout::Frames | Layout::Auto => {
            for d in subdirs {
                let mask = d.join("grass_mask.png");
                let Some(image) = frame_image(d)? else {
                    continue; // not a frame folder
                };
                if !mask.is_file() {
                    // Never skipped silently: a frame without its truth would vanish from the
                    // figures unnoticed.
                    return Err(DatasetError::FrameWithoutMask { image, mask });
                }
                out.push(Sample {
                    name: d
                        .file_name()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    image,
                    label: Label::Mask(mask),
                });
            }
        }
        Layout::Patches => {
            for d in subdirs {
                let class = d
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let grass = class.to_ascii_lowercase().starts_with("grass");
                // A frame's image and mask read as two patches of the class would score the
                // mask as a photo.
                if matches!(frame_image(d), Ok(Some(_))) && d.join("grass_mask.png").is_file() {
                    return Err(DatasetError::FrameAsPatches { dir: d.clone() });
                }
                for f in list_dir(d)? {
                    if f.is_file() && is_image(&f) {
                        out.push(Sample {
                            name: format!("{class}/{}", stem(&f)),
                            image: f,
                            label: Label::Class {
                                name: class.clone(),
                                grass,
                            },
                        });
                    }
                }
            }
        }
    }
    if out.is_empty() {
        return Err(DatasetError::Empty {
            path: dir.to_owned(),
            expected: "frame folders with rgb.jpg|rgb.png + grass_mask.png, or class folders of patch images".to_owned(),
        });
    }
    Ok(out)
}

/// Pairs images with masks by file stem (layout b). A mask may be named `<stem>.png` or
/// `<stem>_mask.png`.
///
/// # Errors
/// [`DatasetError`] when a folder cannot be listed, is empty, or an image has no mask.
pub fn discover_paired(images: &Path, masks: &Path) -> Result<Vec<Sample>, DatasetError> {
    // A mask folder that cannot be listed is named as such, not as each image's missing mask.
    list_dir(masks)?;
    let mut pairs: Vec<(String, PathBuf, PathBuf)> = Vec::new();
    for f in list_dir(images)? {
        if !(f.is_file() && is_image(&f)) {
            continue;
        }
        let s = stem(&f);
        let candidates = [
            masks.join(format!("{s}.png")),
            masks.join(format!("{s}_mask.png")),
        ];
        // One folder for both: a mask is not an image of its own.
        let is_file = |p: &PathBuf| p.is_file() && !same_file(p, &f);
        let mask = match candidates.each_ref().map(is_file) {
            [true, true] => {
                return Err(DatasetError::Ambiguous {
                    first: candidates[0].clone(),
                    second: candidates[1].clone(),
                    what: "two masks for one image",
                })
            }
            [true, false] => candidates[0].clone(),
            [false, true] => candidates[1].clone(),
            [false, false] if candidates.iter().any(|c| same_file(c, &f)) => continue,
            [false, false] => {
                return Err(DatasetError::MissingMask {
                    image: f.clone(),
                    expected: candidates[0].clone(),
                })
            }
        };
        pairs.push((s, f, mask));
    }
    // ... nor is another image's mask in the image folder an image.
    let masks_used: std::collections::HashSet<PathBuf> =
        pairs.iter().map(|p| canonical(&p.2)).collect();
    pairs.retain(|(_, f, _)| !masks_used.contains(&canonical(f)));
    let mut out: Vec<Sample> = Vec::with_capacity(pairs.len());
    let mut by_stem: std::collections::HashMap<String, PathBuf> = Default::default();
    for (name, image, mask) in pairs {
        if let Some(other) = by_stem.insert(name.clone(), image.clone()) {
            return Err(DatasetError::Ambiguous {
                first: other,
                second: image,
                what: "two images of one stem would pair with one mask and count twice",
            });
        }
        out.push(Sample {
            name,
            image,
            label: Label::Mask(mask),
        });
    }
    if out.is_empty() {
        return Err(DatasetError::Empty {
            path: images.to_owned(),
            expected: "PNG or JPEG images".to_owned(),
        });
    }
    Ok(out)
}

/// The path with links and `..` resolved, or as given when it cannot be.
fn canonical(p: &Path) -> PathBuf {
    p.canonicalize().unwrap_or_else(|_| p.to_owned())
}

/// Whether two paths name one file (through links or `..` alike).
fn same_file(a: &Path, b: &Path) -> bool {
    canonical(a) == canonical(b)
}

/// Reads a sample's image and truth, checking that a mask matches its image.
///
/// # Errors
/// [`DatasetError::Frame`] for an unreadable or truncated file, [`DatasetError::MaskSize`].
pub fn load(sample: &Sample) -> Result<Loaded, DatasetError> {
    let image = frame::load_rgb(&sample.image)?;
    let truth = match &sample.label {
        Label::Mask(p) => {
            let m = frame::load_mask(p)?;
            if m.width != image.width || m.height != image.height {
                return Err(DatasetError::MaskSize {
                    mask: p.clone(),
                    image: sample.image.clone(),
                    mask_width: m.width,
                    mask_height: m.height,
                    width: image.width,
                    height: image.height,
                });
            }
            Truth::Mask(m)
        }
        Label::Class { grass, .. } => Truth::Whole { grass: *grass },
    };
    Ok(Loaded { image, truth })
}

/// A mask pixel's meaning: `>= 192` grass, `< 64` not grass, otherwise (128) ignored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelTruth {
    Grass,
    Obstacle,
    Ignore,
}

pub fn pixel_truth(v: u8) -> PixelTruth {
    if v >= 192 {
        PixelTruth::Grass
    } else if v < 64 {
        PixelTruth::Obstacle
    } else {
        PixelTruth::Ignore
    }
}

/// Pixel counts of one block by truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BlockCounts {
    pub grass: usize,
    pub obstacle: usize,
    pub ignore: usize,
}

impl BlockCounts {
    /// The scoring rule: `None` (skipped) when more than half the block is ignored, else grass
    /// when at least 50 % of the non-ignored pixels are grass.
    pub fn is_grass(&self) -> Option<bool> {
        let n = self.grass + self.obstacle + self.ignore;
        if self.ignore * 2 > n {
            None
        } else {
            Some(self.grass * 2 >= self.grass + self.obstacle)
        }
    }

    /// Every labelled pixel is grass and at most half is ignored (training samples).
    pub fn is_pure_grass(&self) -> bool {
        self.is_grass().is_some() && self.obstacle == 0 && self.grass > 0
    }
}

/// Truth counts of cell `i` of `grid`.
pub fn block_counts(truth: &Truth, grid: &BlockGrid, i: usize) -> BlockCounts {
    let n = grid.block_area();
    match truth {
        Truth::Whole { grass: true } => BlockCounts {
            grass: n,
            ..Default::default()
        },
        Truth::Whole { grass: false } => BlockCounts {
            obstacle: n,
            ..Default::default()
        },
        Truth::Mask(m) => {
            let (x0, y0) = grid.origin(i);
            let mut c = BlockCounts::default();
            for y in y0..y0 + grid.block {
                for &v in &m.data[y * m.width + x0..y * m.width + x0 + grid.block] {
                    match pixel_truth(v) {
                        PixelTruth::Grass => c.grass += 1,
                        PixelTruth::Obstacle => c.obstacle += 1,
                        PixelTruth::Ignore => c.ignore += 1,
                    }
                }
            }
            c
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_folders_are_not_read_as_patch_folders() {
        let dir = tempfile::tempdir().unwrap();
        let frame = dir.path().join("iid000001");
        std::fs::create_dir_all(&frame).unwrap();
        for f in ["rgb.jpg", "grass_mask.png"] {
            std::fs::write(frame.join(f), b"").unwrap();
        }
        assert_eq!(discover(dir.path(), Layout::Auto).unwrap().len(), 1);
        let e = discover(dir.path(), Layout::Patches)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("iid000001") && e.contains("--layout frames"),
            "{e}"
        );
    }

    #[test]
    fn paired_folders_refuse_two_images_or_two_masks_of_one_stem_and_may_be_one_folder() {
        let dir = tempfile::tempdir().unwrap();
        let (img, msk, both) = (
            dir.path().join("img"),
            dir.path().join("msk"),
            dir.path().join("both"),
        );
        for d in [&img, &msk, &both] {
            std::fs::create_dir_all(d).unwrap();
        }
        let touch = |p: PathBuf| std::fs::write(p, b"").unwrap();
        touch(img.join("w0.jpg"));
        touch(msk.join("w0.png"));
        assert_eq!(discover_paired(&img, &msk).unwrap().len(), 1);
        // Two masks for one image: which one was used went unsaid.
        touch(msk.join("w0_mask.png"));
        let e = discover_paired(&img, &msk).unwrap_err().to_string();
        assert!(
            e.contains("w0.png")
                && e.contains("w0_mask.png")
                && e.contains("two masks for one image"),
            "{e}"
        );
        std::fs::remove_file(msk.join("w0_mask.png")).unwrap();
        // Two images of one stem: both paired with w0.png, counted twice.
        touch(img.join("w0.png"));
        let e = discover_paired(&img, &msk).unwrap_err().to_string();
        assert!(e.contains("count twice"), "{e}");
        // One folder for images and `_mask` masks: the masks are not images of their own.
        touch(both.join("a.jpg"));
        touch(both.join("a_mask.png"));
        touch(both.join("b.png"));
        touch(both.join("b_mask.png"));
        let found = discover_paired(&both, &both).unwrap();
        let mut names: Vec<&str> = found.iter().map(|s| s.name.as_str()).collect();
        names.sort();
        assert_eq!(names, ["a", "b"]);
        assert!(found.iter().all(
            |s| matches!(&s.label, Label::Mask(m) if m.ends_with(format!("{}_mask.png", s.name)))
        ));
    }

    #[test]
    fn the_split_is_deterministic_and_roughly_sixty_twenty_twenty() {
        let names: Vec<String> = (0..1000).map(|i| format!("iid{i:06}")).collect();
        let count = |s: Split| names.iter().filter(|n| split_of(n) == s).count();
        // Pinned, so the shipped model's validation split cannot move between runs or
        // machines: FNV-1a 64 mod 100 computed independently (Python; "a" hashes to
        // 0xaf63dc4c8601ec8c, the published FNV-1a test vector): 96, 77, 66, 18, 93.
        for (name, split) in [
            ("a", Split::Test),
            ("iid000004", Split::Validation),
            ("iid000005", Split::Validation),
            ("iid000100", Split::Train),
            ("iid001234", Split::Test),
        ] {
            assert_eq!(split_of(name), split, "{name}");
        }
        let (tr, va, te) = (
            count(Split::Train),
            count(Split::Validation),
            count(Split::Test),
        );
        assert!((550..650).contains(&tr) && (150..250).contains(&va) && (150..250).contains(&te));
    }

    #[test]
    fn a_block_is_grass_at_half_and_skipped_when_mostly_ignored() {
        let c = |grass, obstacle, ignore| BlockCounts {
            grass,
            obstacle,
            ignore,
        };
        assert_eq!(c(5, 5, 0).is_grass(), Some(true));
        assert_eq!(c(4, 6, 0).is_grass(), Some(false));
        assert_eq!(c(3, 2, 5).is_grass(), Some(true));
        assert_eq!(c(2, 2, 6).is_grass(), None);
        assert!(c(8, 0, 2).is_pure_grass());
        assert!(!c(8, 1, 1).is_pure_grass());
    }
}
