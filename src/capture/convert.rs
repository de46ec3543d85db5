//! Every camera pixel format → packed RGB8, in one place, so each backend only maps its own
//! format names onto [`PixelFormat`] and every conversion is tested once.
//!
//! Shape: `convert(format, width, height, stride, src, dst)` with a caller-owned `dst` (kornia's
//! API shape): no allocation (except MJPEG, whose decoder allocates; documented below), sizes
//! checked once up front, so a truncated or short buffer is an error and never a panic.
//!
//! Conventions, chosen to match what the devices send:
//! - YUV 4:2:2 (YUYV = Y0 U Y1 V, UYVY = U Y0 V Y1; IIDC "YUV422" and GenICam "YUV422Packed"
//!   are UYVY) uses ITU-R BT.601 limited range ("studio swing", Y 16..235), integer fixed point
//!   with 8 fractional bits: `R = (298(Y-16) + 409(V-128) + 128) >> 8`, etc. An odd width takes
//!   `ceil(width/2)` macropixels per row; the last pixel uses the first Y of the last pair.
//! - Bayer: bilinear demosaic. Definition (the reference implements exactly this): a pixel's own
//!   colour is its sample; each other colour is the rounded mean of the samples of that colour in
//!   its 3x3 neighbourhood that lie inside the image (0 if there is none, e.g. a 1x1 image).
//!   The fast path computes the interior with fixed neighbour patterns and the border with the
//!   reference, and a proptest checks they agree on every size.
//! - `stride`: bytes from one row to the next in `src` (V4L2 `bytesperline`); 0 = packed.

/// Pixel formats the backends deliver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    Rgb8,
    Bgr8,
    /// 8-bit grey (V4L2 GREY, GenICam Mono8).
    Mono8,
    Yuyv,
    Uyvy,
    BayerRggb8,
    BayerBggr8,
    BayerGrbg8,
    BayerGbrg8,
    /// Motion JPEG: each buffer is one JPEG image.
    Mjpeg,
}

/// All formats, for tests and `grassd cameras`.
pub const ALL_FORMATS: [PixelFormat; 10] = [
    PixelFormat::Rgb8,
    PixelFormat::Bgr8,
    PixelFormat::Mono8,
    PixelFormat::Yuyv,
    PixelFormat::Uyvy,
    PixelFormat::BayerRggb8,
    PixelFormat::BayerBggr8,
    PixelFormat::BayerGrbg8,
    PixelFormat::BayerGbrg8,
    PixelFormat::Mjpeg,
];

impl PixelFormat {
    /// Minimum bytes per row for `width` pixels (`None` for compressed formats).
    pub fn min_stride(self, width: usize) -> Option<usize> {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => Some(width * 3),
            PixelFormat::Yuyv | PixelFormat::Uyvy => Some(width.div_ceil(2) * 4),
            PixelFormat::Mjpeg => None,
            _ => Some(width),
        }
    }

    /// Bytes a packed frame of this size occupies (`None` for compressed formats).
    pub fn frame_len(self, width: usize, height: usize) -> Option<usize> {
        self.min_stride(width).map(|s| s * height)
    }

    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Rgb8 => "RGB24",
            PixelFormat::Bgr8 => "BGR24",
            PixelFormat::Mono8 => "GREY",
            PixelFormat::Yuyv => "YUYV",
            PixelFormat::Uyvy => "UYVY",
            PixelFormat::BayerRggb8 => "RGGB",
            PixelFormat::BayerBggr8 => "BGGR",
            PixelFormat::BayerGrbg8 => "GRBG",
            PixelFormat::BayerGbrg8 => "GBRG",
            PixelFormat::Mjpeg => "MJPG",
        }
    }

    /// Colour (0 R, 1 G, 2 B) of the Bayer sample at (x, y), `None` if not Bayer.
    fn bayer_color(self, x: usize, y: usize) -> Option<usize> {
        // Pattern as the 2x2 top-left cell read row by row.
        let p: [usize; 4] = match self {
            PixelFormat::BayerRggb8 => [0, 1, 1, 2],
            PixelFormat::BayerBggr8 => [2, 1, 1, 0],
            PixelFormat::BayerGrbg8 => [1, 0, 2, 1],
            PixelFormat::BayerGbrg8 => [1, 2, 0, 1],
            _ => return None,
        };
        Some(p[(y & 1) * 2 + (x & 1)])
    }
}

impl std::fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a buffer could not be converted.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConvertError {
    #[error("{format} {width}x{height}: source holds {got} bytes, needs {want}")]
    Truncated {
        format: PixelFormat,
        width: usize,
        height: usize,
        want: usize,
        got: usize,
    },
    #[error("{format} {width}x{height}: stride {stride} is shorter than a row ({min} bytes)")]
    Stride {
        format: PixelFormat,
        width: usize,
        height: usize,
        stride: usize,
        min: usize,
    },
    #[error("destination holds {got} bytes, a {width}x{height} RGB8 frame needs {want}")]
    Destination {
        width: usize,
        height: usize,
        want: usize,
        got: usize,
    },
    #[error("empty frame size {width}x{height}")]
    Empty { width: usize, height: usize },
    #[error("MJPEG frame does not decode: {reason}")]
    Jpeg { reason: String },
    #[error("MJPEG frame is {got_width}x{got_height}, expected {width}x{height}")]
    JpegSize {
        width: usize,
        height: usize,
        got_width: usize,
        got_height: usize,
    },
}

/// Converts one frame to packed RGB8 in `dst` (`width * height * 3` bytes).
///
/// # Errors
/// A size problem ([`ConvertError::Truncated`], [`ConvertError::Stride`],
/// [`ConvertError::Destination`], [`ConvertError::Empty`]) or an undecodable MJPEG frame.
///
/// # Example
/// ```
/// use grassd::capture::convert::{convert, PixelFormat};
/// let grey = [0u8, 128, 255];
/// let mut rgb = [0u8; 9];
/// convert(PixelFormat::Mono8, 3, 1, 0, &grey, &mut rgb)?;
/// assert_eq!(rgb, [0, 0, 0, 128, 128, 128, 255, 255, 255]);
/// # Ok::<(), grassd::capture::ConvertError>(())
/// ```
pub fn convert(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    src: &[u8],
    dst: &mut [u8],
) -> Result<(), ConvertError> {
    let stride = check(format, width, height, stride, src, dst)?;
    match format {
        PixelFormat::Rgb8 => {
            for y in 0..height {
                dst[y * width * 3..(y + 1) * width * 3]
                    .copy_from_slice(&src[y * stride..y * stride + width * 3]);
            }
        }
        PixelFormat::Bgr8 => {
            for y in 0..height {
                let s = &src[y * stride..y * stride + width * 3];
                let d = &mut dst[y * width * 3..(y + 1) * width * 3];
                for (d, s) in d.chunks_exact_mut(3).zip(s.chunks_exact(3)) {
                    d[0] = s[2];
                    d[1] = s[1];
                    d[2] = s[0];
                }
            }
        }
        PixelFormat::Mono8 => {
            for y in 0..height {
                let s = &src[y * stride..y * stride + width];
                let d = &mut dst[y * width * 3..(y + 1) * width * 3];
                for (d, &v) in d.chunks_exact_mut(3).zip(s) {
                    d[0] = v;
                    d[1] = v;
                    d[2] = v;
                }
            }
        }
        PixelFormat::Yuyv | PixelFormat::Uyvy => {
            // Byte offsets of Y0, U, Y1, V in a macropixel.
            let (y0, u, y1, v) = if format == PixelFormat::Yuyv {
                (0, 1, 2, 3)
            } else {
                (1, 0, 3, 2)
            };
            let pairs = width / 2;
            for y in 0..height {
                let s = &src[y * stride..y * stride + width.div_ceil(2) * 4];
                let d = &mut dst[y * width * 3..(y + 1) * width * 3];
                // Full pairs: the chroma terms are shared by both pixels of a macropixel.
                for (d, m) in d.chunks_exact_mut(6).zip(s.chunks_exact(4)).take(pairs) {
                    let c = Chroma::new(m[u], m[v]);
                    c.put(m[y0], &mut d[0..3]);
                    c.put(m[y1], &mut d[3..6]);
                }
                if width % 2 == 1 {
                    let m = &s[pairs * 4..pairs * 4 + 4];
                    Chroma::new(m[u], m[v]).put(m[y0], &mut d[pairs * 6..pairs * 6 + 3]);
                }
            }
        }
        PixelFormat::BayerRggb8
        | PixelFormat::BayerBggr8
        | PixelFormat::BayerGrbg8
        | PixelFormat::BayerGbrg8 => bayer_fast(format, width, height, stride, src, dst),
        PixelFormat::Mjpeg => mjpeg(width, height, src, dst)?,
    }
    Ok(())
}

/// Validates sizes; returns the effective stride.
fn check(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    src: &[u8],
    dst: &[u8],
) -> Result<usize, ConvertError> {
    if width == 0 || height == 0 {
        return Err(ConvertError::Empty { width, height });
    }
    let want = width * height * 3;
    if dst.len() != want {
        return Err(ConvertError::Destination {
            width,
            height,
            want,
            got: dst.len(),
        });
    }
    let Some(min) = format.min_stride(width) else {
        return Ok(0);
    };
    let stride = if stride == 0 { min } else { stride };
    if stride < min {
        return Err(ConvertError::Stride {
            format,
            width,
            height,
            stride,
            min,
        });
    }
    // The last row only needs its pixels, not the padding after them.
    let need = stride * (height - 1) + min;
    if src.len() < need {
        return Err(ConvertError::Truncated {
            format,
            width,
            height,
            want: need,
            got: src.len(),
        });
    }
    Ok(stride)
}

#[inline]
fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// The chroma part of [`yuv_to_rgb`], computed once per 4:2:2 macropixel.
struct Chroma {
    r: i32,
    g: i32,
    b: i32,
}

impl Chroma {
    #[inline]
    fn new(u: u8, v: u8) -> Self {
        let d = u as i32 - 128;
        let e = v as i32 - 128;
        Self {
            r: 409 * e + 128,
            g: -100 * d - 208 * e + 128,
            b: 516 * d + 128,
        }
    }

    /// Same arithmetic as [`yuv_to_rgb`] (the tests check they agree).
    #[inline]
    fn put(&self, y: u8, out: &mut [u8]) {
        let c = 298 * (y as i32 - 16);
        out[0] = clamp_u8((c + self.r) >> 8);
        out[1] = clamp_u8((c + self.g) >> 8);
        out[2] = clamp_u8((c + self.b) >> 8);
    }
}

/// BT.601 limited-range YCbCr → RGB, 8.8 fixed point.
#[inline]
pub fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = y as i32 - 16;
    let d = u as i32 - 128;
    let e = v as i32 - 128;
    [
        clamp_u8((298 * c + 409 * e + 128) >> 8),
        clamp_u8((298 * c - 100 * d - 208 * e + 128) >> 8),
        clamp_u8((298 * c + 516 * d + 128) >> 8),
    ]
}

/// The Bayer reference: the module-level definition, pixel by pixel.
pub fn bayer_reference(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    src: &[u8],
    dst: &mut [u8],
) {
    for y in 0..height {
        for x in 0..width {
            bayer_pixel(format, width, height, stride, src, dst, x, y);
        }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline]
fn bayer_pixel(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    src: &[u8],
    dst: &mut [u8],
    x: usize,
    y: usize,
) {
    let own = format.bayer_color(x, y).unwrap_or(1);
    let mut sum = [0u32; 3];
    let mut n = [0u32; 3];
    for ny in y.saturating_sub(1)..=(y + 1).min(height - 1) {
        for nx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
            let c = format.bayer_color(nx, ny).unwrap_or(1);
            sum[c] += src[ny * stride + nx] as u32;
            n[c] += 1;
        }
    }
    let o = (y * width + x) * 3;
    for c in 0..3 {
        dst[o + c] = if c == own {
            src[y * stride + x]
        } else {
            (sum[c] + n[c] / 2).checked_div(n[c]).unwrap_or(0) as u8
        };
    }
}

/// Fast bilinear demosaic: fixed neighbour patterns inside, the reference on the 1-pixel border.
fn bayer_fast(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    src: &[u8],
    dst: &mut [u8],
) {
    if width < 3 || height < 3 {
        return bayer_reference(format, width, height, stride, src, dst);
    }
    for y in 0..height {
        if y == 0 || y == height - 1 {
            for x in 0..width {
                bayer_pixel(format, width, height, stride, src, dst, x, y);
            }
            continue;
        }
        bayer_pixel(format, width, height, stride, src, dst, 0, y);
        bayer_pixel(format, width, height, stride, src, dst, width - 1, y);
        let up = &src[(y - 1) * stride..(y - 1) * stride + width];
        let mid = &src[y * stride..y * stride + width];
        let dn = &src[(y + 1) * stride..(y + 1) * stride + width];
        let row = &mut dst[y * width * 3..(y + 1) * width * 3];
        for x in 1..width - 1 {
            let c = format.bayer_color(x, y).unwrap_or(1);
            let s = mid[x] as u32;
            let cross =
                (up[x] as u32 + dn[x] as u32 + mid[x - 1] as u32 + mid[x + 1] as u32 + 2) / 4;
            let diag =
                (up[x - 1] as u32 + up[x + 1] as u32 + dn[x - 1] as u32 + dn[x + 1] as u32 + 2) / 4;
            let horiz = (mid[x - 1] as u32 + mid[x + 1] as u32).div_ceil(2);
            let vert = (up[x] as u32 + dn[x] as u32).div_ceil(2);
            let px = match c {
                0 => [s, cross, diag],
                2 => [diag, cross, s],
                _ => {
                    // Green: the horizontal neighbours are the colour of this row's other sample.
                    let row_other = format.bayer_color(x + 1, y).unwrap_or(0);
                    if row_other == 0 {
                        [horiz, s, vert]
                    } else {
                        [vert, s, horiz]
                    }
                }
            };
            let o = x * 3;
            row[o] = px[0] as u8;
            row[o + 1] = px[1] as u8;
            row[o + 2] = px[2] as u8;
        }
    }
}

/// MJPEG: decode with the strict JPEG decoder ([`crate::frame::decode_jpeg_into`]) straight
/// into `dst`. The decoder keeps internal buffers of its own, so this path allocates per frame
/// (MJPEG cameras are the exception to the zero-allocation rule; raw formats are preferred on
/// the mower).
fn mjpeg(width: usize, height: usize, src: &[u8], dst: &mut [u8]) -> Result<(), ConvertError> {
    let jpeg_err = |reason: String| ConvertError::Jpeg { reason };
    let (w, h) = crate::frame::jpeg_size(src).map_err(jpeg_err)?;
    if (w, h) != (width, height) {
        return Err(ConvertError::JpegSize {
            width,
            height,
            got_width: w,
            got_height: h,
        });
    }
    // A short frame (the driver cut it, or lost packets) would decode with a made-up tail:
    // refused, as for files.
    crate::frame::decode_jpeg_into(src, &mut dst[..width * height * 3]).map_err(jpeg_err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn run(f: PixelFormat, w: usize, h: usize, src: &[u8]) -> Vec<u8> {
        let mut d = vec![0; w * h * 3];
        convert(f, w, h, 0, src, &mut d).unwrap();
        d
    }

    /// Float BT.601 limited range, rounded: the straightforward reference for the fixed point.
    fn yuv_ref(y: u8, u: u8, v: u8) -> [u8; 3] {
        let c = (y as f64 - 16.0) * 255.0 / 219.0;
        let d = (u as f64 - 128.0) * 255.0 / 224.0;
        let e = (v as f64 - 128.0) * 255.0 / 224.0;
        let r = c + 1.402 * e;
        let g = c - 0.344136 * d - 0.714136 * e;
        let b = c + 1.772 * d;
        [r, g, b].map(|x| x.round().clamp(0.0, 255.0) as u8)
    }

    #[test]
    fn rgb24_is_copied_and_bgr24_is_swapped() {
        let src = [1, 2, 3, 4, 5, 6];
        assert_eq!(run(PixelFormat::Rgb8, 2, 1, &src), src);
        assert_eq!(run(PixelFormat::Bgr8, 2, 1, &src), [3, 2, 1, 6, 5, 4]);
    }

    #[test]
    fn grey_is_replicated_into_three_channels() {
        assert_eq!(
            run(PixelFormat::Mono8, 1, 2, &[7, 200]),
            [7, 7, 7, 200, 200, 200]
        );
    }

    #[test]
    fn yuyv_and_uyvy_map_hand_worked_bt601_values() {
        // White (Y 235), black (Y 16), neutral chroma.
        assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        // Y 126: C = 110, 298*110 = 32780, +128 = 32908, >>8 = 128.
        assert_eq!(yuv_to_rgb(126, 128, 128), [128, 128, 128]);
        // BT.601 red (81, 90, 240): R = (298*65 + 409*112 + 128)>>8 = 255, G = 2>>8 = 0,
        // B = (19370 - 516*38 + 128)>>8 = -110>>8 -> 0.
        assert_eq!(yuv_to_rgb(81, 90, 240), [255, 0, 0]);
        // YUYV macropixel Y0 U Y1 V with two different Y: white then black.
        assert_eq!(
            run(PixelFormat::Yuyv, 2, 1, &[235, 128, 16, 128]),
            [255, 255, 255, 0, 0, 0]
        );
        // Same pixels in UYVY order.
        assert_eq!(
            run(PixelFormat::Uyvy, 2, 1, &[128, 235, 128, 16]),
            [255, 255, 255, 0, 0, 0]
        );
    }

    #[test]
    fn fixed_point_yuv_agrees_with_the_float_formula_within_one() {
        for y in (0..=255).step_by(5) {
            for u in (0..=255).step_by(15) {
                for v in (0..=255).step_by(15) {
                    let a = yuv_to_rgb(y, u as u8, v as u8);
                    let b = yuv_ref(y, u as u8, v as u8);
                    for c in 0..3 {
                        assert!(
                            (a[c] as i32 - b[c] as i32).abs() <= 1,
                            "yuv {y} {u} {v}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_per_macropixel_chroma_path_equals_yuv_to_rgb_for_every_input() {
        let mut out = [0u8; 3];
        for y in 0..=255u8 {
            for u in (0..=255u8).step_by(3) {
                for v in (0..=255u8).step_by(3) {
                    Chroma::new(u, v).put(y, &mut out);
                    assert_eq!(out, yuv_to_rgb(y, u, v));
                }
            }
        }
    }

    #[test]
    fn yuyv_with_odd_width_uses_the_first_luma_of_the_last_pair() {
        // 3 pixels wide -> 2 macropixels (8 bytes) per row.
        let src = [235, 128, 16, 128, 126, 128, 0, 128];
        assert_eq!(
            run(PixelFormat::Yuyv, 3, 1, &src),
            [255, 255, 255, 0, 0, 0, 128, 128, 128]
        );
    }

    #[test]
    fn bayer_rggb_2x2_gives_hand_worked_bilinear_values() {
        // R=100 G=50 (top right) G=70 (bottom left) B=10.
        let src = [100, 50, 70, 10];
        let d = run(PixelFormat::BayerRggb8, 2, 2, &src);
        // (0,0) R: own 100; G mean(50,70)=60; B 10.
        assert_eq!(&d[0..3], &[100, 60, 10]);
        // (1,0) G: R 100, own 50, B 10.
        assert_eq!(&d[3..6], &[100, 50, 10]);
        // (1,1) B: R 100, G 60, own 10.
        assert_eq!(&d[9..12], &[100, 60, 10]);
    }

    #[test]
    fn bayer_interior_pixel_of_each_pattern_is_bilinear() {
        // 3x3 with the centre at (1,1), asymmetric so the channel assignment is visible.
        let src2 = [0, 10, 0, 20, 99, 40, 0, 30, 0];
        // RGGB: (1,1) is B. R = diag mean(0,0,0,0)=0, G = cross mean(10,20,40,30)=25.
        let d = run(PixelFormat::BayerRggb8, 3, 3, &src2);
        assert_eq!(&d[12..15], &[0, 25, 99]);
        // BGGR: (1,1) is R.
        let d = run(PixelFormat::BayerBggr8, 3, 3, &src2);
        assert_eq!(&d[12..15], &[99, 25, 0]);
        // GRBG: (1,1) is G, its row (y=1) is B G B: horizontal neighbours are B, vertical are R.
        let d = run(PixelFormat::BayerGrbg8, 3, 3, &src2);
        assert_eq!(&d[12..15], &[20, 99, 30]); // R=(10+30)/2, B=(20+40)/2
                                               // GBRG: (1,1) is G, row y=1 is R G R: horizontal R, vertical B.
        let d = run(PixelFormat::BayerGbrg8, 3, 3, &src2);
        assert_eq!(&d[12..15], &[30, 99, 20]);
    }

    #[test]
    fn a_1x1_bayer_image_has_zero_for_missing_colours() {
        assert_eq!(run(PixelFormat::BayerGbrg8, 1, 1, &[9]), [0, 9, 0]);
    }

    #[test]
    fn mjpeg_decodes_a_real_frame_to_its_size() {
        let bytes = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/fixtures/replay/weed00.jpg"
        ))
        .unwrap();
        let want = crate::frame::decode_rgb(std::path::Path::new("weed00.jpg"), &bytes).unwrap();
        let got = run(PixelFormat::Mjpeg, want.width, want.height, &bytes);
        assert_eq!(got, want.data);
        let mut d = vec![0; 4 * 4 * 3];
        assert!(matches!(
            convert(PixelFormat::Mjpeg, 4, 4, 0, &bytes, &mut d),
            Err(ConvertError::JpegSize { .. })
        ));
        // A frame the driver cut short would decode with a grey tail: refused.
        let mut d = vec![0; want.data.len()];
        let cut = convert(
            PixelFormat::Mjpeg,
            want.width,
            want.height,
            0,
            &bytes[..bytes.len() / 2],
            &mut d,
        );
        assert!(
            matches!(&cut, Err(ConvertError::Jpeg { reason }) if reason.contains("truncated JPEG")),
            "{cut:?}"
        );
    }

    #[test]
    fn truncated_sources_short_strides_and_bad_destinations_are_errors() {
        for f in ALL_FORMATS {
            let mut d = vec![0; 4 * 3 * 3];
            let len = f.frame_len(4, 3).unwrap_or(10);
            let src = vec![0u8; len - 1];
            let r = convert(f, 4, 3, 0, &src, &mut d);
            assert!(r.is_err(), "{f}: {r:?}");
            if f != PixelFormat::Mjpeg {
                assert!(
                    matches!(r, Err(ConvertError::Truncated { .. })),
                    "{f}: {r:?}"
                );
                assert!(matches!(
                    convert(f, 4, 3, 1, &[0; 100], &mut d),
                    Err(ConvertError::Stride { .. })
                ));
            }
            let mut short = vec![0; 5];
            assert!(matches!(
                convert(f, 4, 3, 0, &[0; 200], &mut short),
                Err(ConvertError::Destination { .. })
            ));
            assert!(matches!(
                convert(f, 0, 3, 0, &[], &mut []),
                Err(ConvertError::Empty { .. })
            ));
        }
    }

    #[test]
    fn a_padded_stride_skips_the_padding() {
        // 2x2 GREY with 3-byte rows (1 padding byte), last row unpadded.
        let src = [1, 2, 0xEE, 3, 4];
        let mut d = [0u8; 12];
        convert(PixelFormat::Mono8, 2, 2, 3, &src, &mut d).unwrap();
        assert_eq!(d, [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4]);
    }

    proptest! {
        #[test]
        fn fast_bayer_matches_the_reference_on_every_size(
            w in 1usize..12, h in 1usize..12, pad in 0usize..3, p in 0usize..4,
            seed in proptest::collection::vec(any::<u8>(), 200)
        ) {
            let f = [PixelFormat::BayerRggb8, PixelFormat::BayerBggr8,
                     PixelFormat::BayerGrbg8, PixelFormat::BayerGbrg8][p];
            let stride = w + pad;
            let src: Vec<u8> = (0..stride * h).map(|i| seed[i % seed.len()].wrapping_add((i / 7) as u8)).collect();
            let mut a = vec![0; w * h * 3];
            let mut b = vec![0; w * h * 3];
            convert(f, w, h, stride, &src, &mut a).unwrap();
            bayer_reference(f, w, h, stride, &src, &mut b);
            prop_assert_eq!(a, b);
        }

        #[test]
        fn yuv_fast_path_matches_per_pixel_reference(
            w in 1usize..9, h in 1usize..5, uyvy in any::<bool>(),
            bytes in proptest::collection::vec(any::<u8>(), 200)
        ) {
            let f = if uyvy { PixelFormat::Uyvy } else { PixelFormat::Yuyv };
            let stride = w.div_ceil(2) * 4;
            let src = &bytes[..stride * h];
            let got = run(f, w, h, src);
            for y in 0..h {
                for x in 0..w {
                    let m = &src[y * stride + (x / 2) * 4..][..4];
                    let (yy, u, v) = if uyvy { (m[1 + (x & 1) * 2], m[0], m[2]) } else { (m[(x & 1) * 2], m[1], m[3]) };
                    let want = yuv_ref(yy, u, v);
                    for c in 0..3 {
                        prop_assert!((got[(y * w + x) * 3 + c] as i32 - want[c] as i32).abs() <= 1);
                    }
                }
            }
        }

        #[test]
        fn packed_formats_match_a_per_pixel_reference_with_any_stride(
            w in 1usize..10, h in 1usize..6, pad in 0usize..4, p in 0usize..3,
            bytes in proptest::collection::vec(any::<u8>(), 400)
        ) {
            let f = [PixelFormat::Rgb8, PixelFormat::Bgr8, PixelFormat::Mono8][p];
            let bpp = if f == PixelFormat::Mono8 { 1 } else { 3 };
            let stride = w * bpp + pad;
            let src = &bytes[..stride * h];
            let mut got = vec![0; w * h * 3];
            convert(f, w, h, stride, src, &mut got).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let s = &src[y * stride + x * bpp..];
                    let want = match f {
                        PixelFormat::Rgb8 => [s[0], s[1], s[2]],
                        PixelFormat::Bgr8 => [s[2], s[1], s[0]],
                        _ => [s[0], s[0], s[0]],
                    };
                    prop_assert_eq!(&got[(y * w + x) * 3..(y * w + x) * 3 + 3], &want[..]);
                }
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic_any_converter(
            p in 0usize..10, w in 0usize..20, h in 0usize..20, stride in 0usize..70,
            dst_len in 0usize..1300,
            bytes in proptest::collection::vec(any::<u8>(), 0..1500)
        ) {
            let mut d = vec![0; dst_len];
            let _ = convert(ALL_FORMATS[p], w, h, stride, &bytes, &mut d);
            let mut d = vec![0; w * h * 3];
            let _ = convert(ALL_FORMATS[p], w, h, stride, &bytes, &mut d);
        }
    }
}
