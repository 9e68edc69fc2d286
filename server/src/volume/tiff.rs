//! Multi-page grayscale TIFF stacks (microscopy): page = z slice, row = y, column = x.
//!
//! 8-, 16-, 32- and 64-bit unsigned, signed and float samples, any compression the `tiff`
//! crate decodes (Deflate, LZW, PackBits, none). All pages must have the same size and sample
//! type; colour, palette and alpha images are refused. TIFF rarely carries a usable spacing
//! (resolution tags are in pixels per inch or centimetre and usually 1/1), so the spacing comes
//! from [`ReadOptions::spacing`], else 1 mm; either way it is recorded in `Modality::notes`.
//! Placement: voxel (i, j, k) at (i·sx, j·sy, k·sz), file space = world (RAS).

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use glam::{DMat4, DVec3};
use tiff::ColorType;
use tiff::decoder::{Decoder, DecodingResult};

use super::read::{check_dims, spacing_or_default};
use super::{Modality, ReadOptions, Result, VolumeError, Voxels};

fn tiff_err(path: &Path, page: usize, e: tiff::TiffError) -> VolumeError {
    match e {
        tiff::TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            VolumeError::format(path, format!("truncated: page {page} ends before its data ({io})"))
        }
        tiff::TiffError::IoError(io) => VolumeError::io(path, io),
        other => VolumeError::format(path, format!("TIFF page {page}: {other}")),
    }
}

fn colour_name(c: ColorType) -> String {
    format!("{c:?}")
}

/// Reads a multi-page grayscale TIFF as one volume, pages along z.
pub fn read_tiff(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let file = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut dec = Decoder::new(BufReader::new(file)).map_err(|e| tiff_err(path, 0, e))?;
    let budget = opts.voxel_budget();

    // Pass 1: walk the pages' directories only (no pixel data) to learn the size of the stack,
    // check that every page agrees, and check the budget before anything is allocated.
    let (width, height) = dec.dimensions().map_err(|e| tiff_err(path, 0, e))?;
    let colour = dec.colortype().map_err(|e| tiff_err(path, 0, e))?;
    let mut pages: u64 = 0;
    loop {
        let page = pages as usize;
        let (w, h) = dec.dimensions().map_err(|e| tiff_err(path, page, e))?;
        let c = dec.colortype().map_err(|e| tiff_err(path, page, e))?;
        match c {
            ColorType::Gray(8 | 16 | 32 | 64) => {}
            ColorType::Gray(bits) => {
                return Err(VolumeError::UnknownType {
                    path: path.to_path_buf(),
                    name: format!("{bits}-bit grayscale (page {page}); mmvi reads 8, 16, 32 and 64 bits"),
                });
            }
            other => {
                return Err(VolumeError::format(
                    path,
                    format!(
                        "page {page} is a colour image ({}): mmvi reads grayscale stacks only",
                        colour_name(other)
                    ),
                ));
            }
        }
        if (w, h) != (width, height) {
            return Err(VolumeError::format(
                path,
                format!(
                    "page {page} is {w}×{h} but page 0 is {width}×{height}: all pages must have one size"
                ),
            ));
        }
        if c != colour {
            return Err(VolumeError::format(
                path,
                format!("page {page} has sample type {c:?} but page 0 has {colour:?}"),
            ));
        }
        pages += 1;
        // Stop walking as soon as the stack is over budget (a looping or huge chain of pages).
        if (width as u64).saturating_mul(height as u64).saturating_mul(pages) > budget {
            let voxels = (width as u64).saturating_mul(height as u64).saturating_mul(pages);
            return Err(VolumeError::TooLarge { path: path.to_path_buf(), voxels, limit: budget });
        }
        if !dec.more_images() {
            break;
        }
        dec.next_image().map_err(|e| tiff_err(path, page + 1, e))?;
    }

    // Pass 2: decode the pages.
    dec.seek_to_image(0).map_err(|e| tiff_err(path, 0, e))?;
    let mut voxels: Option<Voxels> = None;
    let mut ty_dims = None;
    for page in 0..pages as usize {
        opts.cancel.check()?;
        if page > 0 {
            dec.next_image().map_err(|e| tiff_err(path, page, e))?;
        }
        let img = dec.read_image().map_err(|e| tiff_err(path, page, e))?;
        let page_voxels = width as usize * height as usize;
        let ty = match &img {
            DecodingResult::U8(_) => super::VoxelType::U8,
            DecodingResult::I8(_) => super::VoxelType::I8,
            DecodingResult::U16(_) => super::VoxelType::U16,
            DecodingResult::I16(_) => super::VoxelType::I16,
            DecodingResult::U32(_) => super::VoxelType::U32,
            DecodingResult::I32(_) => super::VoxelType::I32,
            DecodingResult::F32(_) => super::VoxelType::F32,
            DecodingResult::F64(_) => super::VoxelType::F64,
            DecodingResult::U64(_) | DecodingResult::I64(_) | DecodingResult::F16(_) => {
                return Err(VolumeError::UnknownType {
                    path: path.to_path_buf(),
                    name: format!("{colour:?} samples of page {page} (u64, i64 and f16 are not supported)"),
                });
            }
        };
        if ty_dims.is_none() {
            let (dims, count, _) =
                check_dims(path, "pages", [width as u64, height as u64, pages], ty, budget)?;
            ty_dims = Some(dims);
            voxels = Some(with_capacity(ty, count));
        }
        let Some(acc) = voxels.as_mut() else {
            return Err(VolumeError::format(path, "no voxel buffer for page 0"));
        };
        append(path, page, page_voxels, acc, img)?;
    }
    let dims = ty_dims.ok_or_else(|| VolumeError::format(path, "no pages"))?;
    let voxels = voxels.ok_or_else(|| VolumeError::format(path, "no pages"))?;

    let mut notes = Vec::new();
    let spacing = spacing_or_default(opts, path, &mut notes);
    let affine = DMat4::from_scale(DVec3::from(spacing));
    let mut m = Modality::new(super::read::file_stem(path), dims, voxels, affine);
    m.file_space = "RAS".into();
    m.notes = notes;
    Ok(m)
}

fn with_capacity(ty: super::VoxelType, n: usize) -> Voxels {
    use super::VoxelType as T;
    match ty {
        T::U8 => Voxels::U8(Vec::with_capacity(n)),
        T::I8 => Voxels::I8(Vec::with_capacity(n)),
        T::U16 => Voxels::U16(Vec::with_capacity(n)),
        T::I16 => Voxels::I16(Vec::with_capacity(n)),
        T::U32 => Voxels::U32(Vec::with_capacity(n)),
        T::I32 => Voxels::I32(Vec::with_capacity(n)),
        T::F32 => Voxels::F32(Vec::with_capacity(n)),
        T::F64 => Voxels::F64(Vec::with_capacity(n)),
    }
}

fn append(path: &Path, page: usize, expected: usize, acc: &mut Voxels, img: DecodingResult) -> Result<()> {
    macro_rules! push {
        ($($v:ident),*) => {
            match (acc, img) {
                $((Voxels::$v(a), DecodingResult::$v(d)) => {
                    if d.len() != expected {
                        return Err(VolumeError::format(path, format!(
                            "page {page} decoded to {} samples, expected {expected} (one sample per pixel)", d.len())));
                    }
                    a.extend_from_slice(&d);
                })*
                (a, _) => {
                    return Err(VolumeError::format(path, format!(
                        "page {page} has another sample type than page 0 ({})", a.voxel_type().name())));
                }
            }
        };
    }
    push!(U8, I8, U16, I16, U32, I32, F32, F64);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;
    use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};

    fn write_stack<C: colortype::ColorType>(
        path: &Path,
        w: u32,
        h: u32,
        pages: &[Vec<C::Inner>],
        comp: Compression,
    ) where
        [C::Inner]: tiff::encoder::TiffValue,
    {
        let mut buf = Cursor::new(Vec::new());
        {
            let mut enc = TiffEncoder::new(&mut buf).unwrap().with_compression(comp);
            for p in pages {
                enc.write_image::<C>(w, h, p).unwrap();
            }
        }
        std::fs::write(path, buf.into_inner()).unwrap();
    }

    #[test]
    fn tiff_stack_of_every_type_and_compression() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (5u32, 3u32);
        let n = (w * h) as usize;
        let comps = [Compression::Uncompressed, Compression::Lzw, Compression::Deflate(DeflateLevel::Fast)];
        for (ci, comp) in comps.into_iter().enumerate() {
            let p = dir.path().join(format!("u16_{ci}.tif"));
            let pages: Vec<Vec<u16>> =
                (0..4).map(|z| (0..n).map(|i| (z * 1000 + i * 37) as u16).collect()).collect();
            write_stack::<colortype::Gray16>(&p, w, h, &pages, comp);
            let m = read_tiff(&p, &ReadOptions::default()).unwrap();
            assert_eq!(m.dims, [5, 3, 4]);
            assert_eq!(m.voxels, Voxels::U16(pages.concat()));
            assert_eq!(m.spacing(), [1.0; 3]);
            assert!(m.notes.iter().any(|s| s.contains("assumed 1 mm")), "{:?}", m.notes);
        }
        let p = dir.path().join("u8.tif");
        write_stack::<colortype::Gray8>(&p, w, h, &[vec![1u8; n], vec![2u8; n]], Compression::Lzw);
        let opts = ReadOptions { spacing: Some([0.5, 0.5, 2.0]), ..Default::default() };
        let m = read_tiff(&p, &opts).unwrap();
        assert_eq!(m.voxel_type(), super::super::VoxelType::U8);
        assert_eq!(m.spacing(), [0.5, 0.5, 2.0]);
        assert_eq!(m.world_from_voxel.transform_point3(DVec3::new(1.0, 1.0, 1.0)), DVec3::new(0.5, 0.5, 2.0));

        let p = dir.path().join("i16.tif");
        write_stack::<colortype::GrayI16>(&p, w, h, &[vec![-5i16; n]], Compression::Uncompressed);
        assert_eq!(read_tiff(&p, &ReadOptions::default()).unwrap().voxels, Voxels::I16(vec![-5; n]));
        let p = dir.path().join("u32.tif");
        write_stack::<colortype::Gray32>(
            &p,
            w,
            h,
            &[vec![70000u32; n], vec![3; n]],
            Compression::Deflate(DeflateLevel::Fast),
        );
        let m = read_tiff(&p, &ReadOptions::default()).unwrap();
        assert_eq!(m.value_range, [3.0, 70000.0]);
        let p = dir.path().join("i32.tif");
        write_stack::<colortype::GrayI32>(&p, w, h, &[vec![-70000i32; n]], Compression::Uncompressed);
        assert_eq!(
            read_tiff(&p, &ReadOptions::default()).unwrap().voxel_type(),
            super::super::VoxelType::I32
        );
        let p = dir.path().join("f32.tif");
        write_stack::<colortype::Gray32Float>(&p, w, h, &[vec![0.25f32; n]], Compression::Lzw);
        assert_eq!(read_tiff(&p, &ReadOptions::default()).unwrap().voxels, Voxels::F32(vec![0.25; n]));
    }

    #[test]
    fn tiff_refuses_colour_mixed_sizes_and_budget() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.tif");
        write_stack::<colortype::RGB8>(&p, 2, 2, &[vec![0u8; 12]], Compression::Uncompressed);
        let e = read_tiff(&p, &ReadOptions::default()).unwrap_err().to_string();
        assert!(e.contains("rgb.tif") && e.contains("colour"), "{e}");

        let p = dir.path().join("mixed.tif");
        let mut buf = Cursor::new(Vec::new());
        {
            let mut enc = TiffEncoder::new(&mut buf).unwrap();
            enc.write_image::<colortype::Gray8>(4, 4, &[0u8; 16]).unwrap();
            enc.write_image::<colortype::Gray8>(2, 2, &[0u8; 4]).unwrap();
        }
        std::fs::write(&p, buf.into_inner()).unwrap();
        let e = read_tiff(&p, &ReadOptions::default()).unwrap_err().to_string();
        assert!(e.contains("mixed.tif") && e.contains("page 1 is 2×2"), "{e}");

        let p = dir.path().join("big.tif");
        write_stack::<colortype::Gray8>(&p, 4, 4, &[vec![0u8; 16], vec![0u8; 16]], Compression::Uncompressed);
        let e = read_tiff(&p, &ReadOptions { max_voxels: Some(20), ..Default::default() }).unwrap_err();
        assert!(matches!(e, VolumeError::TooLarge { voxels: 32, limit: 20, .. }), "{e}");

        let p = dir.path().join("cut.tif");
        let mut b = std::fs::read(dir.path().join("big.tif")).unwrap();
        b.truncate(b.len() / 2);
        std::fs::write(&p, &b).unwrap();
        let e = read_tiff(&p, &ReadOptions::default()).unwrap_err().to_string();
        assert!(e.contains("cut.tif"), "{e}");
    }
}
