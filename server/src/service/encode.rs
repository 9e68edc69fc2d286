//! Frame encoding (JPEG for interactive frames, PNG for lossless stills). Called on blocking
//! threads (`spawn_blocking`), never on the render thread.

use std::io::Cursor;
use std::time::{Duration, Instant};

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbaImage};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Png,
    Jpeg,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Jpeg => "jpeg",
        }
    }

    pub fn mime(self) -> &'static str {
        match self {
            Format::Png => "image/png",
            Format::Jpeg => "image/jpeg",
        }
    }
}

impl From<super::config::StillFormat> for Format {
    fn from(f: super::config::StillFormat) -> Self {
        match f {
            super::config::StillFormat::Png => Format::Png,
            super::config::StillFormat::Jpeg => Format::Jpeg,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("encoding {format}: {message}")]
pub struct EncodeError {
    pub format: &'static str,
    pub message: String,
}

/// Encodes an RGBA8 frame. PNG keeps all four channels (lossless); JPEG drops alpha (the
/// renderers resolve onto an opaque background). `quality` (1–100) only matters for JPEG.
pub fn encode(img: &RgbaImage, format: Format, quality: u8) -> Result<(Vec<u8>, Duration), EncodeError> {
    let t0 = Instant::now();
    let err = |e: image::ImageError| EncodeError { format: format.name(), message: e.to_string() };
    let (w, h) = img.dimensions();
    let mut out = Vec::with_capacity((w as usize * h as usize) / 2 + 1024);
    match format {
        Format::Png => {
            // Fast deflate with the Sub filter: several times faster than the default adaptive
            // filter at a modest size cost, which matters on CPU-only servers.
            PngEncoder::new_with_quality(Cursor::new(&mut out), CompressionType::Fast, FilterType::Sub)
                .write_image(img.as_raw(), w, h, ExtendedColorType::Rgba8)
                .map_err(err)?;
        }
        Format::Jpeg => {
            let rgb: Vec<u8> = img.as_raw().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            JpegEncoder::new_with_quality(Cursor::new(&mut out), quality.clamp(1, 100))
                .write_image(&rgb, w, h, ExtendedColorType::Rgb8)
                .map_err(err)?;
        }
    }
    Ok((out, t0.elapsed()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_is_lossless_and_jpeg_decodes() {
        let img = RgbaImage::from_fn(37, 21, |x, y| image::Rgba([x as u8 * 5, y as u8 * 9, 77, 255]));
        let (png, _) = encode(&img, Format::Png, 0).unwrap();
        let back = image::load_from_memory(&png).unwrap().to_rgba8();
        assert_eq!(back, img);
        let (jpg, _) = encode(&img, Format::Jpeg, 90).unwrap();
        let back = image::load_from_memory(&jpg).unwrap();
        assert_eq!((back.width(), back.height()), (37, 21));
    }
}
