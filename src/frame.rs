//! Images as the pipeline sees them: packed RGB8 owned buffers and borrowed views, plus
//! reading and writing image files with errors that name the file and the reason.
//!
//! Every stage works on [`RgbView`] (a borrowed `&[u8]`, 3 bytes per pixel, rows packed with no
//! padding) so capture buffers, decoded files and synthetic scenes all flow through the same
//! code without copies. Input files are read through one bounded reader ([`read_input`]: regular
//! files only, with a size limit); JPEG is decoded strictly by zune-jpeg ([`jpeg_decoder`]:
//! damaged data is an error, not grey blocks), PNG by the `image` crate.

use std::path::{Path, PathBuf};

/// An owned packed RGB8 image: `data.len() == width * height * 3`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// A borrowed packed RGB8 image.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u8],
}

/// An owned 8-bit single-channel image (masks, grey pictures).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// Why an image could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    // The I/O error is the `#[source]`, not part of the message, so `{:#}` prints it once.
    #[error("{}: cannot read", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a readable PNG or JPEG image ({reason})", path.display())]
    Decode { path: PathBuf, reason: String },
    #[error("{}: cannot write: {reason}", path.display())]
    Write { path: PathBuf, reason: String },
    #[error("buffer of {got} bytes does not hold a {width}x{height} RGB8 image ({want} bytes)")]
    BufferSize {
        width: usize,
        height: usize,
        want: usize,
        got: usize,
    },
    #[error("image is empty (0x0)")]
    Empty,
    #[error("{}: not a grass mask: {reason} (a mask is a grey image of 255 = grass, 0 = not grass, 128 = ignore)", path.display())]
    Mask { path: PathBuf, reason: String },
}

impl RgbImage {
    /// A black image.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    /// Wraps a buffer, checking its size.
    pub fn from_raw(width: usize, height: usize, data: Vec<u8>) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn view(&self) -> RgbView<'_> {
        RgbView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }

    /// Pixel at (x, y) as [r, g, b].
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    pub fn put_pixel(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        let i = (y * self.width + x) * 3;
        self.data[i..i + 3].copy_from_slice(&rgb);
    }
}

impl<'a> RgbView<'a> {
    /// Wraps a borrowed buffer, checking its size.
    pub fn new(width: usize, height: usize, data: &'a [u8]) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn to_owned(&self) -> RgbImage {
        RgbImage {
            width: self.width,
            height: self.height,
            data: self.data.to_vec(),
        }
    }
}

fn check_len(width: usize, height: usize, got: usize) -> Result<(), FrameError> {
    if width == 0 || height == 0 {
        return Err(FrameError::Empty);
    }
    let want = width * height * 3;
    if got != want {
        return Err(FrameError::BufferSize {
            width,
            height,
            want,
            got,
        });
    }
    Ok(())
}

/// Largest text input (config, calibration) grassd reads.
pub const MAX_TEXT_FILE: u64 = 16 << 20;
/// Largest model file or image grassd reads.
pub const MAX_DATA_FILE: u64 = 512 << 20;
/// Largest raw replay capture grassd reads (it is held in memory whole, as one buffer per
/// frame).
pub const MAX_RAW_FILE: u64 = 8 << 30;

/// Reads an input file whole, refusing what is not a regular file (a FIFO or a device would
/// block or never end) or is larger than `max` bytes, with the reason in the error.
pub fn read_input(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let (file, len) = open_input(path, max)?;
    let mut bytes = Vec::with_capacity(len as usize);
    // `take`: a file that grows while it is read still stops at the bound.
    file.take(max + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("grew past the {max} bytes this input may have while being read"),
        ));
    }
    Ok(bytes)
}

/// Opens an input file with [`read_input`]'s checks (a regular file of at most `max` bytes),
/// for a reader that takes it in pieces; returns it with its length.
///
/// The checks are made on the opened file, so a path swapped for another file between a check
/// and the open cannot slip past them; non-blocking, so a FIFO (which blocks an open until a
/// writer comes) is refused rather than waited on. Reads of a regular file never block.
pub fn open_input(path: &Path, max: u64) -> std::io::Result<(std::fs::File, u64)> {
    use std::io::{Error, ErrorKind};
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file"
        };
        return Err(Error::new(ErrorKind::InvalidInput, what));
    }
    if meta.len() > max {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} bytes, more than the {max} this input may have",
                meta.len()
            ),
        ));
    }
    Ok((file, meta.len()))
}

/// [`read_input`] of a text file (UTF-8; a leading byte-order mark, which some Windows
/// editors write, is dropped rather than reported as a syntax error at line 1).
pub fn read_input_text(path: &Path, max: u64) -> std::io::Result<String> {
    let mut bytes = read_input(path, max)?;
    if bytes.starts_with("\u{feff}".as_bytes()) {
        bytes.drain(..3);
    }
    String::from_utf8(bytes)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, FrameError> {
    read_input(path, MAX_DATA_FILE).map_err(|source| FrameError::Read {
        path: path.to_owned(),
        source,
    })
}

fn decode(path: &Path, bytes: &[u8]) -> Result<image::DynamicImage, FrameError> {
    let err = |reason: String| FrameError::Decode {
        path: path.to_owned(),
        reason,
    };
    let (w, h) = image_size(path, bytes)?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        let mut rgb = vec![0u8; w * h * 3];
        decode_jpeg_into(bytes, &mut rgb).map_err(err)?;
        let img = image::RgbImage::from_raw(w as u32, h as u32, rgb)
            .ok_or_else(|| err("decoded size does not match the header".into()))?;
        return Ok(image::DynamicImage::ImageRgb8(img));
    }
    // No EXIF rotation: pixels are used in their stored orientation (datasets/README.md).
    let mut reader = png_reader(bytes).map_err(err)?;
    reader.limits(decode_limits());
    reader.decode().map_err(|e| err(e.to_string()))
}

/// The largest image side grassd accepts anywhere (camera frames, replay images, calibrations,
/// fault injections): beyond any camera, and what keeps one image's buffers bounded.
pub const MAX_IMAGE_SIDE: usize = 16_384;

/// The most pixels one image file may hold: 64 Mpixel (256 MiB as RGBA, the largest form an
/// image takes here), far beyond any camera or dataset frame. A file of a few kilobytes can
/// claim any size in its header; this and [`MAX_IMAGE_SIDE`] are checked against the header
/// before anything is allocated.
pub const MAX_IMAGE_PIXELS: usize = 64 << 20;

fn decode_limits() -> image::Limits {
    let mut l = image::Limits::default();
    l.max_image_width = Some(MAX_IMAGE_SIDE as u32);
    l.max_image_height = Some(MAX_IMAGE_SIDE as u32);
    l.max_alloc = Some(4 * MAX_IMAGE_PIXELS as u64);
    l
}

fn png_reader(bytes: &[u8]) -> Result<image::ImageReader<std::io::Cursor<&[u8]>>, String> {
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())
}

/// An image file's width and height, from its header alone: what to compare with the size
/// a camera or a mask must have before decoding it. Sizes beyond [`MAX_IMAGE_SIDE`] or
/// [`MAX_IMAGE_PIXELS`] are refused here.
pub fn image_size(path: &Path, bytes: &[u8]) -> Result<(usize, usize), FrameError> {
    let err = |reason: String| FrameError::Decode {
        path: path.to_owned(),
        reason,
    };
    let (w, h) = if bytes.starts_with(&[0xFF, 0xD8]) {
        // A file cut inside its headers is named truncated, not a header error.
        jpeg_end(bytes).map_err(err)?;
        let (_, w, h) = jpeg_decoder(bytes).map_err(err)?;
        (w, h)
    } else {
        let (w, h) = png_reader(bytes)
            .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()))
            .map_err(err)?;
        (w as usize, h as usize)
    };
    if w == 0 || h == 0 {
        return Err(FrameError::Empty);
    }
    if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE || w * h > MAX_IMAGE_PIXELS {
        return Err(err(format!(
            "{w}x{h} is larger than an image may be here ({MAX_IMAGE_SIDE} pixels a side, {} Mpixel)",
            MAX_IMAGE_PIXELS >> 20
        )));
    }
    Ok((w, h))
}

/// The strict JPEG decoder of [`jpeg_decoder`], reading from a byte slice.
pub type JpegDecoder<'a> = zune_jpeg::JpegDecoder<zune_core::bytestream::ZCursor<&'a [u8]>>;

/// A JPEG decoder over `bytes`, headers read, RGB8 out, with the image's width and height.
/// Strict: damaged entropy-coded data (a bad Huffman code, a marker in the wrong place) is an
/// error; `image`'s own JPEG path decodes it leniently into garbage pixels, which a classifier
/// must never see. Frames bigger than [`MAX_IMAGE_SIDE`] on a side are refused.
fn jpeg_decoder(bytes: &[u8]) -> Result<(JpegDecoder<'_>, usize, usize), String> {
    jpeg_decoder_with(bytes, true)
}

fn jpeg_decoder_with(
    bytes: &[u8],
    strict: bool,
) -> Result<(JpegDecoder<'_>, usize, usize), String> {
    use zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default()
        .set_strict_mode(strict)
        .set_max_width(MAX_IMAGE_SIDE)
        .set_max_height(MAX_IMAGE_SIDE)
        .jpeg_set_out_colorspace(zune_core::colorspace::ColorSpace::RGB);
    let mut dec =
        zune_jpeg::JpegDecoder::new_with_options(zune_core::bytestream::ZCursor::new(bytes), opts);
    dec.decode_headers().map_err(|e| e.to_string())?;
    let info = dec.info().ok_or("no image header")?;
    Ok((dec, info.width as usize, info.height as usize))
}

/// The width and height of a JPEG, from its headers.
pub fn jpeg_size(bytes: &[u8]) -> Result<(usize, usize), String> {
    jpeg_decoder(bytes).map(|(_, w, h)| (w, h))
}

/// Where a JPEG's end-of-image marker is: `Ok(Some(i))`, `bytes[i..i + 2] == [FF, D9]`; an
/// error when it has none, so the decoder would fill the missing part with grey and report
/// success; `Ok(None)` when the markers before the first scan are already damaged (the
/// decoder names the damage).
///
/// The marker segments are walked up to the first scan (so an EXIF thumbnail's own marker
/// does not count), then the end-of-image marker is looked for after it: inside
/// entropy-coded data an FF byte is always stuffed as FF 00, so FF D9 cannot appear there,
/// and bytes after it (padding some cameras append) do not matter.
fn jpeg_end(bytes: &[u8]) -> Result<Option<usize>, String> {
    let truncated = |what: &str| format!("truncated JPEG ({what})");
    let mut i = 2;
    let scan = loop {
        while bytes.get(i) == Some(&0xFF) && bytes.get(i + 1) == Some(&0xFF) {
            i += 1; // fill bytes before a marker
        }
        match (bytes.get(i), bytes.get(i + 1)) {
            (Some(0xFF), Some(0xDA)) => break i,
            (Some(0xFF), Some(0x01 | 0xD0..=0xD8)) => i += 2,
            (Some(0xFF), Some(_)) => {
                let Some(len) = bytes.get(i + 2..i + 4) else {
                    return Err(truncated("ends inside a marker"));
                };
                i += 2 + u16::from_be_bytes([len[0], len[1]]) as usize;
            }
            (None, _) | (_, None) => return Err(truncated("no image data")),
            // Not a marker where one must be: let the decoder name the damage.
            _ => return Ok(None),
        }
    };
    match bytes[scan..].windows(2).position(|w| w == [0xFF, 0xD9]) {
        Some(p) => Ok(Some(scan + p)),
        None => Err(truncated("no end-of-image marker")),
    }
}

/// Entropy-coded bytes of all 1 bits (FF, stuffed as FF 00): no Huffman table may assign a
/// code of sixteen 1 bits, so a decoder that reads these as image data fails on them.
const END_PROBE: [u8; 16] = [
    0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00, 0xFF, 0x00,
];

/// Decodes a whole JPEG strictly as RGB8 into `out` (exactly width x height x 3 bytes, as
/// [`jpeg_size`] says). Refused, besides damaged data: a JPEG without its end-of-image marker,
/// and one whose end-of-image marker comes before its last block (a file cut short and
/// closed, a camera frame that lost packets): the decoder would fill the blocks it did not
/// get from zero bits and report success, and a partly made-up frame must never be
/// classified.
///
/// How the second is told: the decoder reads entropy-coded data only up to its last block.
/// So [`END_PROBE`], put just before the end-of-image marker, is never read as image data in
/// a complete JPEG, and is in one that ends early, where it fails to decode. Checked on every
/// JPEG of the shared datasets (161) and on baseline, optimised, restart-marker, grey, 4:4:4
/// and progressive encodings (tests below): complete ones decode to the same pixels,
/// truncated ones are refused. One loss goes unseen: the last byte or two of a progressive
/// JPEG's final refinement scan, whose bits are raw corrections, not Huffman codes; it
/// changes the lowest bit of a few coefficients, not a block.
pub fn decode_jpeg_into(bytes: &[u8], out: &mut [u8]) -> Result<(), String> {
    fn decode(bytes: &[u8], out: &mut [u8]) -> Result<(), String> {
        let (mut dec, w, h) = jpeg_decoder(bytes)?;
        if out.len() != w * h * 3 {
            return Err(format!(
                "{w}x{h} needs {} bytes, not {}",
                w * h * 3,
                out.len()
            ));
        }
        dec.decode_into(out).map_err(|e| e.to_string())
    }
    let Some(end) = jpeg_end(bytes)? else {
        return decode(bytes, out);
    };
    let mut probed = Vec::with_capacity(bytes.len() + END_PROBE.len());
    probed.extend_from_slice(&bytes[..end]);
    probed.extend_from_slice(&END_PROBE);
    probed.extend_from_slice(&bytes[end..]);
    if decode(&probed, out).is_ok() {
        return Ok(());
    }
    // The JPEG's own damage, named by the decoder; else it ends early.
    decode(bytes, out)?;
    Err("truncated JPEG (its image data ends before its last block)".into())
}

/// Decodes PNG or JPEG bytes (already read from `path`, which is only used in errors).
/// A truncated file is an error, never a partly grey image.
pub fn decode_rgb(path: &Path, bytes: &[u8]) -> Result<RgbImage, FrameError> {
    let img = decode(path, bytes)?.into_rgb8();
    let (w, h) = img.dimensions();
    if w == 0 || h == 0 {
        return Err(FrameError::Empty);
    }
    Ok(RgbImage {
        width: w as usize,
        height: h as usize,
        data: img.into_raw(),
    })
}

/// Reads a PNG or JPEG file as RGB8.
pub fn load_rgb(path: &Path) -> Result<RgbImage, FrameError> {
    decode_rgb(path, &read_bytes(path)?)
}

/// The values a grass mask may hold: grass, not grass, ignore.
pub const MASK_VALUES: [u8; 3] = [255, 0, 128];

/// Reads a grass mask: an image whose every pixel is grey (any PNG encoding: 8- or 16-bit,
/// grey, palette or RGB, opaque) with a value in [`MASK_VALUES`]. Anything else is refused,
/// never converted: a colour or 0/1 mask read by luma would silently turn grass into "ignore"
/// or "not grass".
pub fn load_mask(path: &Path) -> Result<GrayImage, FrameError> {
    let bytes = read_bytes(path)?;
    let img = decode(path, &bytes)?;
    let colour = img.color();
    let rgba = img.into_rgba8();
    let (w, h) = rgba.dimensions();
    let mut data = Vec::with_capacity(w as usize * h as usize);
    for (i, p) in rgba.pixels().enumerate() {
        let [r, g, b, a] = p.0;
        if r != g || g != b || a != 255 || !MASK_VALUES.contains(&r) {
            let what = if a != 255 {
                format!("transparent (alpha {a})")
            } else if r != g || g != b {
                format!("the colour ({r}, {g}, {b}) in a {colour:?} image")
            } else {
                format!("{r}")
            };
            return Err(FrameError::Mask {
                path: path.to_owned(),
                reason: format!("pixel ({}, {}) is {what}", i % w as usize, i / w as usize),
            });
        }
        data.push(r);
    }
    Ok(GrayImage {
        width: w as usize,
        height: h as usize,
        data,
    })
}

/// Reads a PNG or JPEG file as 8-bit grey (a colour file is converted by luma).
pub fn load_gray(path: &Path) -> Result<GrayImage, FrameError> {
    let img = decode(path, &read_bytes(path)?)?.into_luma8();
    let (w, h) = img.dimensions();
    Ok(GrayImage {
        width: w as usize,
        height: h as usize,
        data: img.into_raw(),
    })
}

/// Writes an RGB8 image as PNG (whole or not at all: [`write_atomically`]).
pub fn save_rgb_png(path: &Path, img: &RgbImage) -> Result<(), FrameError> {
    save_png(
        path,
        &img.data,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )
}

/// Writes an 8-bit grey image as PNG (whole or not at all: [`write_atomically`]).
pub fn save_gray_png(path: &Path, img: &GrayImage) -> Result<(), FrameError> {
    save_png(
        path,
        &img.data,
        img.width,
        img.height,
        image::ExtendedColorType::L8,
    )
}

fn save_png(
    path: &Path,
    data: &[u8],
    width: usize,
    height: usize,
    colour: image::ExtendedColorType,
) -> Result<(), FrameError> {
    use image::ImageEncoder;
    let write_error = |reason: String| FrameError::Write {
        path: path.to_owned(),
        reason,
    };
    let (w, h) = (u32::try_from(width), u32::try_from(height));
    let (Ok(w), Ok(h)) = (w, h) else {
        return Err(write_error(format!(
            "{width}x{height} is too large for PNG"
        )));
    };
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(data, w, h, colour)
        .map_err(|e| write_error(e.to_string()))?;
    write_atomically(path, &png).map_err(|e| write_error(e.to_string()))
}

/// Writes `bytes` to `path` so that a reader finds the old file or the whole new one, never a
/// part: into a temporary file beside it, flushed to disk, then renamed over it. A model file
/// the daemon loads at its next start, or a frame about to be labelled, must not be left half
/// written by a kill, a power cut or a full disk. The file that is replaced keeps its mode,
/// and its owner where this process may set it (root writing a model for the `grassd` user);
/// a symbolic link at `path` stays a link and its target is replaced (a dangling one gets
/// its target made); another hard link to the old file keeps the old contents. Needs write
/// access to the folder. On failure the temporary file is removed and `path` is untouched.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::MetadataExt;
    use std::sync::atomic::{AtomicU64, Ordering};
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let path = match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => match std::fs::canonicalize(path) {
            Ok(target) => target,
            // Dangling: the link's own target, relative to the link's folder.
            Err(_) => {
                let target = std::fs::read_link(path)?;
                path.parent().unwrap_or(Path::new(".")).join(target)
            }
        },
        _ => path.to_owned(),
    };
    let Some(name) = path.file_name() else {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a file name",
        ));
    };
    let old = std::fs::metadata(&path).ok();
    // Unique per process and call: two writers never share a temporary file.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(
        ".{}.{}.{nanos}.tmp",
        std::process::id(),
        WRITES.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = path.with_file_name(tmp_name);
    let written = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        if let Some(m) = &old {
            f.set_permissions(m.permissions())?;
            // Only root may give the file to another owner; anyone else keeps it.
            let _ = std::os::unix::fs::fchown(&f, Some(m.uid()), Some(m.gid()));
        }
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    // The rename itself is durable once the folder is synced; a folder that cannot be opened
    // for that (permissions) still has the whole file.
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if let Ok(dir) = std::fs::File::open(folder) {
        let _ = dir.sync_all();
    }
    Ok(())
}

pub use crate::msg::{monotonic_ns, now_ns};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_replaces_the_whole_file_or_leaves_the_old_one_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("model.json");
        std::fs::write(&file, b"old model").unwrap();
        write_atomically(&file, b"new model, longer").unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), b"new model, longer");

        // A link stays a link; its target gets the new bytes.
        let target = dir.path().join("model-v2.json");
        std::fs::write(&target, b"v2").unwrap();
        let link = dir.path().join("current.json");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomically(&link, b"v3").unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"v3");

        // The rename fails (a folder is in the way): nothing written, no temporary left.
        let blocked = dir.path().join("taken");
        std::fs::create_dir(&blocked).unwrap();
        std::fs::write(blocked.join("inside"), b"keep").unwrap();
        assert!(write_atomically(&blocked, b"x").is_err());
        assert_eq!(std::fs::read(blocked.join("inside")).unwrap(), b"keep");
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["current.json", "model-v2.json", "model.json", "taken"]
        );

        // The file replaced keeps its mode; a dangling link gets its target made.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o640)).unwrap();
        write_atomically(&file, b"newer").unwrap();
        let mode = std::fs::metadata(&file).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o640);
        let dangling = dir.path().join("dangling.json");
        std::os::unix::fs::symlink("made.json", &dangling).unwrap();
        write_atomically(&dangling, b"m").unwrap();
        assert_eq!(std::fs::read(dir.path().join("made.json")).unwrap(), b"m");
        std::fs::remove_file(&dangling).unwrap();
        std::fs::remove_file(dir.path().join("made.json")).unwrap();

        // A PNG goes the same way and reads back.
        let png = dir.path().join("frame.png");
        let img = RgbImage::from_raw(2, 1, vec![1, 2, 3, 4, 5, 6]).unwrap();
        save_rgb_png(&png, &img).unwrap();
        assert_eq!(load_rgb(&png).unwrap(), img);
    }

    #[test]
    fn inputs_that_are_not_bounded_regular_files_are_refused_not_read_forever() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("f");
        std::fs::write(&file, b"12345").unwrap();
        assert_eq!(read_input(&file, 5).unwrap(), b"12345");
        assert_eq!(read_input_text(&file, 5).unwrap(), "12345");
        let too_big = read_input(&file, 4).unwrap_err().to_string();
        assert!(too_big.contains("5 bytes, more than the 4"), "{too_big}");
        let d = read_input(dir.path(), 100).unwrap_err().to_string();
        assert!(d.contains("a directory"), "{d}");
        // A FIFO with no writer: opening it would block for ever.
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: `c` is a valid NUL-terminated path; mkfifo only creates a file there.
        #[allow(unsafe_code)]
        let r = unsafe { libc::mkfifo(c.as_ptr(), 0o600) };
        assert_eq!(r, 0);
        let f = read_input(&fifo, 100).unwrap_err().to_string();
        assert!(f.contains("not a regular file"), "{f}");
        let dev = read_input(Path::new("/dev/zero"), 100)
            .unwrap_err()
            .to_string();
        assert!(dev.contains("not a regular file"), "{dev}");
        std::fs::write(&file, [0xff, 0xfe]).unwrap();
        let t = read_input_text(&file, 5).unwrap_err().to_string();
        assert!(t.contains("not UTF-8"), "{t}");
        std::fs::write(&file, "\u{feff}ab").unwrap();
        assert_eq!(read_input_text(&file, 5).unwrap(), "ab");
    }

    #[test]
    fn a_jpeg_whose_data_is_damaged_is_refused_where_a_lenient_decoder_makes_pixels_up() {
        let photo = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/fixtures/replay/weed00.jpg"
        ))
        .unwrap();
        let p = Path::new("weed00.jpg");
        let good = decode_rgb(p, &photo).unwrap();
        // The same pixels as the `image` crate's own decoder gives.
        let lenient = image::load_from_memory(&photo).unwrap().into_rgb8();
        assert_eq!(good.data, lenient.into_raw());
        // Markers strewn through the middle of the entropy-coded data; the end stays intact.
        let mut damaged = photo.clone();
        let mid = photo.len() / 2;
        for i in (mid..mid + 64).step_by(2) {
            damaged[i] = 0xFF;
            damaged[i + 1] = 0xB1;
        }
        assert!(
            image::load_from_memory(&damaged).is_ok(),
            "the lenient decoder accepts it"
        );
        let err = decode_rgb(p, &damaged).unwrap_err().to_string();
        assert!(err.contains("weed00.jpg"), "{err}");
        // A grey JPEG comes out as RGB with equal channels.
        let grey: Vec<u8> = (0..64 * 48).map(|i| (i % 251) as u8).collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode(&grey, 64, 48, image::ExtendedColorType::L8)
            .unwrap();
        let rgb = decode_rgb(Path::new("grey.jpg"), &jpeg).unwrap();
        assert_eq!((rgb.width, rgb.height), (64, 48));
        assert!(rgb
            .data
            .chunks_exact(3)
            .all(|px| px[0] == px[1] && px[1] == px[2]));
    }

    #[test]
    fn a_jpeg_is_complete_when_its_scan_ends_whatever_follows_and_truncated_otherwise() {
        let photo = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/fixtures/replay/weed00.jpg"
        ))
        .unwrap();
        let p = Path::new("weed00.jpg");
        let whole = decode_rgb(p, &photo).unwrap();
        let mut padded = photo.clone();
        padded.extend_from_slice(&[0; 100]);
        assert_eq!(
            decode_rgb(p, &padded).unwrap(),
            whole,
            "padding after the end"
        );
        for cut in [photo.len() - 2, photo.len() / 2, 600, 20, 3] {
            let err = decode_rgb(p, &photo[..cut]).unwrap_err().to_string();
            assert!(err.contains("truncated JPEG"), "cut at {cut}: {err}");
        }
    }

    /// A PNG of its signature, header, an empty pixel stream and end: enough for a decoder to
    /// read its size.
    fn png_header_only(width: u32, height: u32) -> Vec<u8> {
        fn crc32(data: &[u8]) -> u32 {
            let mut c = !0u32;
            for &b in data {
                c ^= b as u32;
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xEDB8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
        let mut chunk = |kind: &[u8; 4], data: &[u8]| {
            png.extend_from_slice(&(data.len() as u32).to_be_bytes());
            let body: Vec<u8> = kind.iter().chain(data).copied().collect();
            png.extend_from_slice(&body);
            png.extend_from_slice(&crc32(&body).to_be_bytes());
        };
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&width.to_be_bytes());
        ihdr.extend_from_slice(&height.to_be_bytes());
        ihdr.extend_from_slice(&[1, 0, 0, 0, 0]); // 1-bit grey: 50 KB of zlib could fill it
        chunk(b"IHDR", &ihdr);
        // The start of the pixel data (an empty zlib stream): decoders read the header up to it.
        chunk(b"IDAT", &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
        chunk(b"IEND", &[]);
        png
    }

    #[test]
    fn an_image_whose_header_claims_more_than_an_image_may_be_is_refused_before_decoding() {
        let p = Path::new("huge.png");
        let small = png_header_only(640, 480);
        assert_eq!(image_size(p, &small).unwrap(), (640, 480));
        for (w, h) in [(20_000, 20_000), (100_000, 2), (16_384, 8_192)] {
            let png = png_header_only(w, h);
            for err in [
                image_size(p, &png).unwrap_err().to_string(),
                decode_rgb(p, &png).unwrap_err().to_string(),
            ] {
                assert!(
                    err.contains("huge.png")
                        && err.contains(&format!("{w}x{h} is larger than an image may be")),
                    "{err}"
                );
            }
        }
    }

    /// A JPEG cut short and closed with an end-of-image marker (what a camera frame that lost
    /// packets looks like): the decoder fills the missing blocks and reports success, so it
    /// is refused by [`END_PROBE`]; a complete one decodes to the same pixels as `image`'s own
    /// decoder, in a baseline and a progressive JPEG with restart markers.
    #[test]
    fn a_jpeg_cut_short_and_closed_is_refused_and_a_complete_one_decodes_whole() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
        for name in ["replay/weed00.jpg", "jpeg/weed00-progressive.jpg"] {
            let photo = std::fs::read(root.join(name)).unwrap();
            let p = Path::new(name);
            let whole = decode_rgb(p, &photo).unwrap();
            let lenient = image::load_from_memory(&photo).unwrap().into_rgb8();
            assert_eq!(whole.data, lenient.into_raw(), "{name}");
            let eoi = photo.len() - 2;
            assert_eq!(photo[eoi..], [0xFF, 0xD9], "{name} ends with its marker");
            let mut cuts: Vec<usize> = [0.2, 0.5, 0.8, 0.95, 0.99]
                .iter()
                .map(|f| (eoi as f64 * f) as usize)
                .collect();
            if name.starts_with("replay") {
                // In a baseline JPEG even the last few bytes are Huffman codes.
                cuts.extend([eoi - 3, eoi - 5, eoi - 16]);
            }
            for cut in cuts {
                let mut closed = photo[..cut].to_vec();
                closed.extend_from_slice(&[0xFF, 0xD9]);
                match decode_rgb(p, &closed) {
                    Err(e) => {
                        let e = e.to_string();
                        assert!(
                            e.contains("truncated JPEG") && e.contains(name),
                            "{name} cut at {cut}: {e}"
                        );
                    }
                    Ok(img) => panic!(
                        "{name} cut at {cut} of {eoi} and closed decoded (same as whole: {})",
                        img == whole
                    ),
                }
            }
        }
    }

    #[test]
    fn a_mask_may_be_any_grey_encoding_of_the_three_values() {
        let dir = tempfile::tempdir().unwrap();
        let values = [255u8, 0, 128, 255, 0, 128];
        // RGB with equal channels
        let mut rgb = RgbImage::new(3, 2);
        for (i, &v) in values.iter().enumerate() {
            rgb.put_pixel(i % 3, i / 3, [v, v, v]);
        }
        let rgb_path = dir.path().join("rgb.png");
        save_rgb_png(&rgb_path, &rgb).unwrap();
        // 16-bit grey (v * 257 is v at 8 bits)
        let deep = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(3, 2, |x, y| {
            image::Luma([values[(y * 3 + x) as usize] as u16 * 257])
        });
        let deep_path = dir.path().join("deep.png");
        deep.save(&deep_path).unwrap();
        for p in [&rgb_path, &deep_path] {
            let m = load_mask(p).unwrap();
            assert_eq!(
                (m.width, m.height, m.data.as_slice()),
                (3, 2, &values[..]),
                "{p:?}"
            );
        }
    }

    #[test]
    fn a_mask_with_any_other_value_colour_or_transparency_is_refused_naming_the_pixel() {
        let dir = tempfile::tempdir().unwrap();
        let cases: [([u8; 4], &str); 3] = [
            ([1, 1, 1, 255], "pixel (1, 0) is 1"),
            ([0, 255, 0, 255], "pixel (1, 0) is the colour (0, 255, 0)"),
            ([255, 255, 255, 0], "pixel (1, 0) is transparent (alpha 0)"),
        ];
        for (k, (bad, says)) in cases.into_iter().enumerate() {
            let img = image::RgbaImage::from_fn(2, 1, |x, _| {
                image::Rgba(if x == 1 { bad } else { [255, 255, 255, 255] })
            });
            let path = dir.path().join(format!("bad{k}.png"));
            img.save(&path).unwrap();
            let err = load_mask(&path).unwrap_err().to_string();
            assert!(
                err.contains(&format!("bad{k}.png")) && err.contains(says),
                "{err}"
            );
        }
    }
}
