//! Image containers and file I/O for the fusion: 16-bit depth PNG (mm, 0 = invalid), thermal
//! 16-bit PNG in the Optris PI convention (°C = (raw − 1000) / 10) or 32-bit float TIFF in
//! °C, grey images of any common format for registration, and PNG/TIFF writers.
//!
//! Every reader returns a typed error on unsupported or damaged files; nothing panics. The
//! dimensions a file declares are checked before its pixels are decoded: at most
//! [`MAX_IMAGE_SIDE`] per side and [`MAX_IMAGE_PIXELS`] in all ([`ImageError::TooLarge`]).

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

use thiserror::Error;

pub use super::camera::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE};

/// Errors of image I/O.
#[derive(Debug, Error)]
pub enum ImageError {
    /// The file could not be opened or written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The PNG/TIFF codec failed.
    #[error("{path}: {message}")]
    Codec {
        /// File.
        path: String,
        /// Codec message.
        message: String,
    },
    /// The image has a pixel format this reader does not accept.
    #[error("{path}: {message}")]
    Format {
        /// File.
        path: String,
        /// What was expected.
        message: String,
    },
    /// The file declares an image larger than the readers accept.
    #[error("{path}: image size {width}x{height} is too large (at most {MAX_IMAGE_SIDE} per side and {MAX_IMAGE_PIXELS} pixels)")]
    TooLarge {
        /// File.
        path: String,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
    },
    /// A buffer does not match its stated size.
    #[error("image buffer of {len} values does not match {width}x{height}")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Values in the buffer.
        len: usize,
    },
}

/// `len` is the pixel count of a `width` x `height` image.
fn check_len(width: u32, height: u32, len: usize) -> Result<(), ImageError> {
    if len == width as usize * height as usize {
        Ok(())
    } else {
        Err(ImageError::Size { width, height, len })
    }
}

/// A single-channel `f32` image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageF32 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel values, `width * height`, row-major.
    pub data: Vec<f32>,
}

impl ImageF32 {
    /// Wraps a buffer, checking its length.
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self, ImageError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// An image filled with `value`.
    pub fn filled(width: u32, height: u32, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width as usize * height as usize],
        }
    }

    /// Value at integer pixel (no bounds check beyond the slice's own).
    #[inline]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width as usize + u]
    }

    /// Bilinear sample at pixel coordinates (origin at the centre of the top-left pixel);
    /// `None` outside `[0, w-1] x [0, h-1]`.
    #[inline]
    pub fn bilinear(&self, u: f64, v: f64) -> Option<f32> {
        let w = self.width as usize;
        let h = self.height as usize;
        if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f64 && v <= (h - 1) as f64) {
            return None;
        }
        let u0 = (u as usize).min(w.saturating_sub(2));
        let v0 = (v as usize).min(h.saturating_sub(2));
        let fu = (u - u0 as f64) as f32;
        let fv = (v - v0 as f64) as f32;
        let i = v0 * w + u0;
        let (u1, v1) = (usize::from(w > 1), if h > 1 { w } else { 0 });
        let a = self.data[i];
        let b = self.data[i + u1];
        let c = self.data[i + v1];
        let d = self.data[i + v1 + u1];
        Some((a + (b - a) * fu) + ((c + (d - c) * fu) - (a + (b - a) * fu)) * fv)
    }
}

/// A depth image: z-depth in millimetres, 0 = invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth in mm, row-major; 0 = no measurement.
    pub data: Vec<u16>,
}

impl DepthImage {
    /// Wraps a buffer, checking its length.
    pub fn new(width: u32, height: u32, data: Vec<u16>) -> Result<Self, ImageError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }
}

fn codec(path: &Path, e: impl std::fmt::Display) -> ImageError {
    ImageError::Codec {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Refuses a declared size above the limits, before anything of that size is allocated.
fn check_size(path: &Path, width: u32, height: u32) -> Result<(), ImageError> {
    let pixels = u64::from(width) * u64::from(height);
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE || pixels > MAX_IMAGE_PIXELS as u64 {
        return Err(ImageError::TooLarge {
            path: path.display().to_string(),
            width,
            height,
        });
    }
    Ok(())
}

/// `image::open` with the size checked first: the header is read for the dimensions, then
/// the pixels are decoded under `image`'s own limits as well.
fn open_image(path: &Path) -> Result<image::DynamicImage, ImageError> {
    let reader = || {
        image::ImageReader::open(path).map_err(|source| ImageError::Io {
            path: path.display().to_string(),
            source,
        })
    };
    let (w, h) = reader()?.into_dimensions().map_err(|e| codec(path, e))?;
    check_size(path, w, h)?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    let mut r = reader()?;
    r.limits(limits);
    r.decode().map_err(|e| codec(path, e))
}

fn is_tiff(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
}

/// Metres to the depth image's millimetres: NaN, ±inf, 0, negative and beyond 65.535 m
/// are no return (0); otherwise rounded to the millimetre (below the depth cameras' noise).
#[inline]
pub fn metres_to_depth_mm(m: f64) -> u16 {
    let mm = (m * 1000.0).round();
    if mm.is_finite() && mm >= 1.0 && mm <= f64::from(u16::MAX) {
        mm as u16
    } else {
        0
    }
}

/// Reads a depth image, by extension: `.tif`/`.tiff` as 32- or 64-bit float in metres
/// (ROS `32FC1`; NaN or 0 = no return) or 16-bit in mm, anything else as a 16-bit
/// greyscale PNG in mm (ROS `16UC1`; 0 = no return).
pub fn load_depth(path: &Path) -> Result<DepthImage, ImageError> {
    use tiff::decoder::DecodingResult as D;
    if !is_tiff(path) {
        return load_depth_png(path);
    }
    let (w, h, ct, data) = read_tiff(path)?;
    let mm = match (ct, data) {
        (tiff::ColorType::Gray(32), D::F32(v)) => v
            .into_iter()
            .map(|m| metres_to_depth_mm(f64::from(m)))
            .collect(),
        (tiff::ColorType::Gray(64), D::F64(v)) => v.into_iter().map(metres_to_depth_mm).collect(),
        (tiff::ColorType::Gray(16), D::U16(v)) => v,
        (ct, _) => {
            return Err(ImageError::Format {
                path: path.display().to_string(),
                message: format!(
                    "depth TIFF must be single-channel float in metres (32FC1) or 16-bit in mm (16UC1), got {ct:?}"
                ),
            })
        }
    };
    DepthImage::new(w, h, mm)
}

/// Reads a 16-bit greyscale depth PNG (mm); [`load_depth`] reads TIFF as well.
pub fn load_depth_png(path: &Path) -> Result<DepthImage, ImageError> {
    if is_tiff(path) {
        return load_depth(path);
    }
    let img = open_image(path)?;
    match img {
        image::DynamicImage::ImageLuma16(b) => {
            let (w, h) = b.dimensions();
            DepthImage::new(w, h, b.into_raw())
        }
        other => Err(ImageError::Format {
            path: path.display().to_string(),
            message: format!(
                "depth must be a 16-bit greyscale PNG in mm (16UC1) or a float TIFF in metres (32FC1), got {:?}",
                other.color()
            ),
        }),
    }
}

/// Writes a depth image as a 16-bit greyscale PNG.
pub fn save_depth_png(path: &Path, depth: &DepthImage) -> Result<(), ImageError> {
    let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
        depth.width,
        depth.height,
        depth.data.clone(),
    )
    .ok_or(ImageError::Size {
        width: depth.width,
        height: depth.height,
        len: depth.data.len(),
    })?;
    buf.save(path).map_err(|e| codec(path, e))
}

/// Optris PI raw value to °C.
#[inline]
pub fn optris_raw_to_celsius(raw: u16) -> f32 {
    (f32::from(raw) - 1000.0) / 10.0
}

/// °C to the Optris PI raw value (saturating).
#[inline]
pub fn celsius_to_optris_raw(t: f32) -> u16 {
    (t * 10.0 + 1000.0).round().clamp(0.0, 65535.0) as u16
}

fn read_tiff(
    path: &Path,
) -> Result<(u32, u32, tiff::ColorType, tiff::decoder::DecodingResult), ImageError> {
    let f = File::open(path).map_err(|source| ImageError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut dec = tiff::decoder::Decoder::new(BufReader::new(f)).map_err(|e| codec(path, e))?;
    let (w, h) = dec.dimensions().map_err(|e| codec(path, e))?;
    check_size(path, w, h)?;
    let ct = dec.colortype().map_err(|e| codec(path, e))?;
    let data = dec.read_image().map_err(|e| codec(path, e))?;
    Ok((w, h, ct, data))
}

/// Reads a thermal image in °C: 16-bit PNG/TIFF (Optris raw) or 32-bit float TIFF (°C).
pub fn load_thermal(path: &Path) -> Result<ImageF32, ImageError> {
    use tiff::decoder::DecodingResult as D;
    let fmt = |m: String| ImageError::Format {
        path: path.display().to_string(),
        message: m,
    };
    if is_tiff(path) {
        let (w, h, ct, data) = read_tiff(path)?;
        let vals = match (ct, data) {
            (tiff::ColorType::Gray(32), D::F32(v)) => v,
            (tiff::ColorType::Gray(64), D::F64(v)) => v.into_iter().map(|x| x as f32).collect(),
            (tiff::ColorType::Gray(16), D::U16(v)) => {
                v.into_iter().map(optris_raw_to_celsius).collect()
            }
            (ct, _) => {
                return Err(fmt(format!(
                    "thermal TIFF must be single-channel float (°C) or 16-bit, got {ct:?}"
                )))
            }
        };
        return ImageF32::new(w, h, vals);
    }
    let img = open_image(path)?;
    match img {
        image::DynamicImage::ImageLuma16(b) => {
            let (w, h) = b.dimensions();
            ImageF32::new(
                w,
                h,
                b.into_raw()
                    .into_iter()
                    .map(optris_raw_to_celsius)
                    .collect(),
            )
        }
        other => Err(fmt(format!(
            "thermal PNG must be 16-bit greyscale (Optris PI raw), got {:?}",
            other.color()
        ))),
    }
}

/// Writes a thermal image as a 16-bit Optris PNG.
pub fn save_thermal_png(path: &Path, t: &ImageF32) -> Result<(), ImageError> {
    let raw: Vec<u16> = t.data.iter().map(|&c| celsius_to_optris_raw(c)).collect();
    let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(t.width, t.height, raw).ok_or(
        ImageError::Size {
            width: t.width,
            height: t.height,
            len: t.data.len(),
        },
    )?;
    buf.save(path).map_err(|e| codec(path, e))
}

/// Writes a single-channel 32-bit float TIFF (NaN allowed).
pub fn save_f32_tiff(path: &Path, img: &ImageF32) -> Result<(), ImageError> {
    let f = File::create(path).map_err(|source| ImageError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut enc = tiff::encoder::TiffEncoder::new(BufWriter::new(f)).map_err(|e| codec(path, e))?;
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(img.width, img.height, &img.data)
        .map_err(|e| codec(path, e))
}

/// Reads any image as one grey channel for registration: 8/16-bit grey as is, colour as
/// Rec. 601 luma, float TIFF as is. The scale does not matter to mutual information.
pub fn load_gray(path: &Path) -> Result<ImageF32, ImageError> {
    use tiff::decoder::DecodingResult as D;
    if is_tiff(path) {
        let (w, h, ct, data) = read_tiff(path)?;
        if let (tiff::ColorType::Gray(_), D::F32(v)) = (ct, &data) {
            return ImageF32::new(w, h, v.clone());
        }
    }
    let img = open_image(path)?;
    let (w, h) = (img.width(), img.height());
    let data: Vec<f32> = match img {
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(f32::from).collect(),
        image::DynamicImage::ImageLuma16(b) => b.into_raw().into_iter().map(f32::from).collect(),
        other => other
            .to_rgb32f()
            .pixels()
            .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
            .collect(),
    };
    ImageF32::new(w, h, data)
}

/// Writes an 8-bit RGB PNG from interleaved bytes.
pub fn save_rgb_png(path: &Path, width: u32, height: u32, rgb: Vec<u8>) -> Result<(), ImageError> {
    let len = rgb.len();
    let buf = image::RgbImage::from_raw(width, height, rgb).ok_or(ImageError::Size {
        width,
        height,
        len,
    })?;
    buf.save(path).map_err(|e| codec(path, e))
}

/// Iron-bow-like false colour for `t` in `[0, 1]` (black-blue-magenta-orange-yellow-white),
/// the palette thermal cameras ship with.
pub fn ironbow(t: f32) -> [u8; 3] {
    const STOPS: [(f32, [f32; 3]); 6] = [
        (0.0, [0.0, 0.0, 0.0]),
        (0.2, [30.0, 0.0, 120.0]),
        (0.4, [160.0, 0.0, 150.0]),
        (0.6, [230.0, 80.0, 20.0]),
        (0.8, [255.0, 190.0, 0.0]),
        (1.0, [255.0, 255.0, 230.0]),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    for w in STOPS.windows(2) {
        let (a, ca) = w[0];
        let (b, cb) = w[1];
        if t <= b {
            let f = (t - a) / (b - a);
            return [
                (ca[0] + (cb[0] - ca[0]) * f) as u8,
                (ca[1] + (cb[1] - ca[1]) * f) as u8,
                (ca[2] + (cb[2] - ca[2]) * f) as u8,
            ];
        }
    }
    [255, 255, 230]
}

/// Robust value range: the `lo` and `hi` quantiles of the finite values (`None` if none).
pub fn quantile_range(values: &[f32], lo: f64, hi: f64) -> Option<(f32, f32)> {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let n = v.len();
    let qi = |q: f64| ((q.clamp(0.0, 1.0) * (n - 1) as f64).round() as usize).min(n - 1);
    let (i, j) = (qi(lo), qi(hi));
    let a = *v.select_nth_unstable_by(i, f32::total_cmp).1;
    let b = *v.select_nth_unstable_by(j, f32::total_cmp).1;
    Some((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_interpolates_and_bounds() {
        let img = ImageF32::new(2, 2, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        assert_eq!(img.bilinear(0.5, 0.5), Some(1.5));
        assert_eq!(img.bilinear(1.0, 1.0), Some(3.0));
        assert_eq!(img.bilinear(1.01, 0.0), None);
        assert_eq!(img.bilinear(f64::NAN, 0.0), None);
    }

    #[test]
    fn optris_convention() {
        assert_eq!(optris_raw_to_celsius(1250), 25.0);
        assert_eq!(celsius_to_optris_raw(25.0), 1250);
        assert_eq!(celsius_to_optris_raw(-200.0), 0);
    }

    /// CRC-32 (IEEE) of PNG chunks, for patching a header by hand.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= u32::from(b);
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

    #[test]
    fn declared_sizes_are_refused_before_decoding() {
        let dir = std::env::temp_dir().join(format!("fusion-img-big-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A 1x1 16-bit PNG whose header is patched to claim 40000x40000 (3.2 GB of pixels).
        let p = dir.join("big.png");
        save_depth_png(&p, &DepthImage::new(1, 1, vec![1000]).unwrap()).unwrap();
        let mut png = std::fs::read(&p).unwrap();
        assert_eq!(&png[12..16], b"IHDR");
        png[16..20].copy_from_slice(&40_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&40_000u32.to_be_bytes());
        let crc = crc32(&png[12..29]);
        png[29..33].copy_from_slice(&crc.to_be_bytes());
        std::fs::write(&p, &png).unwrap();
        for r in [
            load_depth_png(&p).map(|_| ()),
            load_thermal(&p).map(|_| ()),
            load_gray(&p).map(|_| ()),
        ] {
            match r {
                Err(e @ ImageError::TooLarge { .. }) => {
                    assert!(e.to_string().contains("big.png"), "{e}");
                }
                other => panic!("{other:?}"),
            }
        }
        // One side too long, as a TIFF (small on disk: 16385 x 1).
        let p = dir.join("wide.tiff");
        save_f32_tiff(&p, &ImageF32::filled(MAX_IMAGE_SIDE + 1, 1, 20.0)).unwrap();
        assert!(matches!(load_thermal(&p), Err(ImageError::TooLarge { .. })));
        assert!(matches!(load_gray(&p), Err(ImageError::TooLarge { .. })));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn float_depth_tiff_in_metres_reads_as_mm() {
        let dir = std::env::temp_dir().join(format!("apache-depth-tiff-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("depth_32fc1.tiff");
        let m = ImageF32::new(3, 2, vec![1.2345, f32::NAN, 0.0, 70.0, -1.0, 0.0004]).unwrap();
        save_f32_tiff(&p, &m).unwrap();
        let d = load_depth(&p).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        assert_eq!(d.data, vec![1235, 0, 0, 0, 0, 0]);
        // The old entry point takes it too, and a PNG still reads as mm.
        assert_eq!(load_depth_png(&p).unwrap(), d);
        let png = dir.join("depth_16uc1.png");
        save_depth_png(&png, &d).unwrap();
        assert_eq!(load_depth(&png).unwrap(), d);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn thermal_files_round_trip() {
        let dir = std::env::temp_dir().join(format!("fusion-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = ImageF32::new(3, 2, vec![20.0, 21.5, -5.0, 30.1, 99.9, 0.0]).unwrap();
        let p = dir.join("t.png");
        save_thermal_png(&p, &t).unwrap();
        let back = load_thermal(&p).unwrap();
        for (a, b) in t.data.iter().zip(&back.data) {
            assert!((a - b).abs() < 0.051);
        }
        let p = dir.join("t.tiff");
        save_f32_tiff(&p, &t).unwrap();
        assert_eq!(load_thermal(&p).unwrap(), t);
        // An 8-bit PNG is not a thermal image.
        save_rgb_png(&dir.join("c.png"), 1, 1, vec![1, 2, 3]).unwrap();
        assert!(matches!(
            load_thermal(&dir.join("c.png")),
            Err(ImageError::Format { .. })
        ));
        assert!(load_depth_png(&dir.join("missing.png")).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
