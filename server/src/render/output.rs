//! Images out of the renderers: the sRGB encoding the shaders use (`shaders/lib/output.wgsl`),
//! the error figure NAE (docs/architecture.md, "Error and speed"), and PNG files written atomically.

use std::path::Path;

/// Mirrors `linear_to_srgb` (shaders/lib/output.wgsl).
pub fn linear_to_srgb(c: f32) -> f32 {
    let x = c.clamp(0.0, 1.0);
    if x <= 0.0031308 { 12.92 * x } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 }
}

/// Inverse of [`linear_to_srgb`].
pub fn srgb_to_linear(s: f32) -> f32 {
    let x = s.clamp(0.0, 1.0);
    if x <= 0.04045 { x / 12.92 } else { ((x + 0.055) / 1.055).powf(2.4) }
}

/// Mirrors `pack_srgb8` (shaders/lib/output.wgsl): clamp, encode, round, alpha 255.
pub fn srgb8(rgb: [f32; 3]) -> [u8; 4] {
    let q = |c: f32| (linear_to_srgb(c) * 255.0 + 0.5).floor() as u8;
    [q(rgb[0]), q(rgb[1]), q(rgb[2]), 255]
}

/// Normalized absolute error (docs/architecture.md): mean over pixels and RGB of |a − b|, both RGBA8
/// images read as [0, 1]. `None` when the sizes differ.
pub fn nae_rgba8(a: &[u8], b: &[u8]) -> Option<f64> {
    if a.len() != b.len() || !a.len().is_multiple_of(4) || a.is_empty() {
        return None;
    }
    let mut sum = 0u64;
    for (pa, pb) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for c in 0..3 {
            sum += (pa[c] as i32 - pb[c] as i32).unsigned_abs() as u64;
        }
    }
    Some(sum as f64 / 255.0 / (a.len() / 4 * 3) as f64)
}

/// NAE of two linear RGBA f32 images (4 floats per pixel), each clamped to [0, 1].
pub fn nae_linear(a: &[f32], b: &[f32]) -> Option<f64> {
    if a.len() != b.len() || !a.len().is_multiple_of(4) || a.is_empty() {
        return None;
    }
    let mut sum = 0f64;
    for (pa, pb) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for c in 0..3 {
            sum += (pa[c].clamp(0.0, 1.0) - pb[c].clamp(0.0, 1.0)).abs() as f64;
        }
    }
    Some(sum / (a.len() / 4 * 3) as f64)
}

/// Errors of writing an image.
#[derive(Debug, thiserror::Error)]
pub enum ImageWriteError {
    #[error("{}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: encoding PNG: {message}", path.display())]
    Encode { path: std::path::PathBuf, message: String },
    #[error("image buffer of {len} bytes does not match {width}x{height} RGBA8")]
    Size { len: usize, width: u32, height: u32 },
}

/// Encodes an RGBA8 image as PNG bytes.
pub fn encode_png(rgba8: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ImageWriteError> {
    if rgba8.len() != width as usize * height as usize * 4 {
        return Err(ImageWriteError::Size { len: rgba8.len(), width, height });
    }
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, rgba8, width, height, image::ExtendedColorType::Rgba8)
        .map_err(|e| ImageWriteError::Encode { path: "<memory>".into(), message: e.to_string() })?;
    Ok(out)
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ImageWriteError> {
    use std::io::Write;
    let io = |source| ImageWriteError::Io { path: path.to_path_buf(), source };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new().prefix(".mmvi-").suffix(".tmp").tempfile_in(dir).map_err(io)?;
    tmp.write_all(bytes).map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// Writes an RGBA8 image as a PNG file, atomically.
pub fn write_png(path: &Path, rgba8: &[u8], width: u32, height: u32) -> Result<(), ImageWriteError> {
    let bytes = encode_png(rgba8, width, height).map_err(|e| match e {
        ImageWriteError::Encode { message, .. } => {
            ImageWriteError::Encode { path: path.to_path_buf(), message }
        }
        other => other,
    })?;
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_round_trip_and_packing() {
        for v in [0.0f32, 0.001, 0.2, 0.5, 0.9, 1.0] {
            assert!((srgb_to_linear(linear_to_srgb(v)) - v).abs() < 1e-5);
        }
        assert_eq!(srgb8([0.0, 1.0, 2.0]), [0, 255, 255, 255]);
        assert_eq!(srgb8([0.5, 0.5, 0.5])[0], 188);
    }

    #[test]
    fn nae_of_known_images() {
        let a = [0u8, 0, 0, 255, 255, 255, 255, 255];
        let b = [255u8, 0, 0, 255, 255, 255, 255, 0];
        assert!((nae_rgba8(&a, &b).unwrap() - 1.0 / 6.0).abs() < 1e-12);
        assert!(nae_rgba8(&a, &b[..4]).is_none());
    }

    #[test]
    fn png_is_written_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        write_png(&p, &[10, 20, 30, 255], 1, 1).unwrap();
        let img = image::open(&p).unwrap().to_rgba8();
        assert_eq!(img.get_pixel(0, 0).0, [10, 20, 30, 255]);
        let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().filter_map(|e| e.ok()).collect();
        assert_eq!(leftovers.len(), 1);
        assert!(write_png(&p, &[0; 3], 1, 1).is_err());
    }
}
