//! Reading a `.mmvi` file as a stream: the preamble and the header first, then the limits
//! ([`MmviLimits`]) and the sizes the header implies against the file's length, and only then
//! the sections, chunk by chunk into their final buffers, hashing as it goes. Nothing is held
//! twice (no copy of the whole file), and nothing is allocated from a length that was not
//! checked against the file and the limits first.
//!
//! The checksum covers everything before the trailer, but the header has to be read before
//! the sections can be. So that a flipped byte is still reported as what it is, a structural
//! error (a header that does not parse, a section length that does not add up) found before
//! the trailer is read hashes the rest of the file (into a fixed buffer) and reports a
//! checksum mismatch instead when the checksum does not match either. Limits are reported as
//! such, at once: a header declaring a huge volume is refused before its payload is read.

use std::io::{self, Read};
use std::path::{Path, PathBuf};

use super::{
    ClusterIds, ClusterTable, ClusteredVolume, END_MAGIC, ErrorVolume, FORMAT_VERSION, FileError, Header,
    MAGIC, MAX_HEADER_BYTES, MmviLimits, PREAMBLE, SECTION_HEAD, TAG_ERROR, TAG_IDS, TAG_TABLE, TRAILER,
};

/// Bytes read at once from a section (a multiple of 4, so IDs never straddle two reads).
const CHUNK: usize = 1 << 20;

/// What a stream read found: the volume (when asked to keep it) and the file's CRC-32.
pub(super) struct StreamRead {
    pub volume: Option<ClusteredVolume>,
    pub crc: u32,
}

struct Stream<R> {
    r: R,
    hasher: crc32fast::Hasher,
    pos: u64,
    len: u64,
    path: PathBuf,
    scratch: Vec<u8>,
}

impl<R: Read> Stream<R> {
    fn io(&self, what: &'static str, need: u64, e: io::Error) -> FileError {
        if e.kind() == io::ErrorKind::UnexpectedEof {
            // The file shrank while it was read.
            FileError::Truncated { what, offset: self.pos, need, len: self.len }
        } else {
            FileError::Io { path: self.path.clone(), source: e }
        }
    }

    /// Fills `buf` from the stream and hashes it.
    fn fill(&mut self, buf: &mut [u8], what: &'static str) -> Result<(), FileError> {
        let need = buf.len() as u64;
        if self.len.saturating_sub(self.pos) < need {
            return Err(FileError::Truncated { what, offset: self.pos, need, len: self.len });
        }
        self.r.read_exact(buf).map_err(|e| self.io(what, need, e))?;
        self.hasher.update(buf);
        self.pos += need;
        Ok(())
    }

    /// Reads `n` bytes in chunks of at most [`CHUNK`], handing each to `f`.
    fn chunks(
        &mut self,
        n: u64,
        what: &'static str,
        mut f: impl FnMut(&[u8]) -> Result<(), FileError>,
    ) -> Result<(), FileError> {
        let mut buf = std::mem::take(&mut self.scratch);
        let mut left = n;
        let mut out = Ok(());
        while left > 0 {
            let k = left.min(CHUNK as u64) as usize;
            buf.resize(k, 0);
            out = self.fill(&mut buf[..k], what).and_then(|_| f(&buf[..k]));
            if out.is_err() {
                break;
            }
            left -= k as u64;
        }
        self.scratch = buf;
        out
    }

    /// Reads the trailer (not hashed) and compares it with what was hashed.
    fn trailer(&mut self) -> Result<u32, FileError> {
        let mut t = [0u8; TRAILER];
        if self.len.saturating_sub(self.pos) != TRAILER as u64 {
            return Err(FileError::Truncated {
                what: "the trailer",
                offset: self.pos,
                need: TRAILER as u64,
                len: self.len,
            });
        }
        self.r.read_exact(&mut t).map_err(|e| self.io("the trailer", TRAILER as u64, e))?;
        self.pos += TRAILER as u64;
        if t[4..] != END_MAGIC {
            return Err(FileError::BadTrailer);
        }
        let stored = u32::from_le_bytes(t[..4].try_into().expect("4 bytes"));
        let computed = self.hasher.clone().finalize();
        if stored != computed {
            return Err(FileError::Checksum { stored, computed });
        }
        Ok(stored)
    }

    /// After a structural error `e` before the trailer: hashes the rest of the body and checks
    /// the trailer; a bad trailer or checksum is the better report, else `e` stands.
    fn settle(&mut self, e: FileError) -> FileError {
        let body = self.len.saturating_sub(TRAILER as u64);
        if self.pos > body {
            return e;
        }
        match self.chunks(body - self.pos, "the body", |_| Ok(())).and_then(|_| self.trailer()) {
            Err(c @ (FileError::Checksum { .. } | FileError::BadTrailer)) => c,
            _ => e,
        }
    }
}

/// Reads a `.mmvi` stream of `len` bytes. `keep`: build the volume; otherwise only verify
/// everything loading verifies (sizes, padding, IDs below K, the checksum), holding nothing.
pub(super) fn read<R: Read>(
    r: R,
    len: u64,
    path: &Path,
    limits: &MmviLimits,
    keep: bool,
) -> Result<StreamRead, FileError> {
    let mut s = Stream {
        r,
        hasher: crc32fast::Hasher::new(),
        pos: 0,
        len,
        path: path.to_path_buf(),
        scratch: Vec::new(),
    };
    let mut pre = [0u8; PREAMBLE];
    let first = len.min(8) as usize;
    s.fill(&mut pre[..first], "the magic")?;
    if first < 8 || pre[..8] != MAGIC {
        return Err(FileError::BadMagic { found: pre[..first].to_vec() });
    }
    if len < PREAMBLE as u64 {
        return Err(FileError::Truncated { what: "the preamble", offset: 0, need: PREAMBLE as u64, len });
    }
    s.fill(&mut pre[8..], "the preamble")?;
    let version = u32::from_le_bytes(pre[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(FileError::UnsupportedVersion { found: version });
    }
    let hlen = u32::from_le_bytes(pre[12..16].try_into().expect("4 bytes"));
    if hlen > MAX_HEADER_BYTES {
        return Err(FileError::HeaderTooLarge { len: hlen as u64 });
    }
    let header_end = PREAMBLE as u64 + hlen as u64;
    if len < header_end {
        return Err(FileError::Truncated {
            what: "the header",
            offset: PREAMBLE as u64,
            need: hlen as u64,
            len,
        });
    }
    let body_start = header_end.div_ceil(8) * 8;
    if len < body_start + TRAILER as u64 {
        return Err(FileError::Truncated {
            what: "the trailer",
            offset: body_start,
            need: TRAILER as u64,
            len,
        });
    }
    let mut hbytes = vec![0u8; hlen as usize];
    s.fill(&mut hbytes, "the header")?;
    let mut pad = [0u8; 8];
    s.fill(&mut pad[..(body_start - header_end) as usize], "the header's padding")?;
    let header = match parse_header(&hbytes) {
        Ok(h) => h,
        Err(e) => return Err(s.settle(e)),
    };
    limits.check(&header.0, header.1 as u64)?;
    if let Err(e) = fits(&header.0, header.1, len, body_start) {
        return Err(s.settle(e));
    }
    match sections(&mut s, header, keep) {
        Ok(r) => Ok(r),
        Err(Structural(e)) => Err(s.settle(e)),
        Err(Final(e)) => Err(e),
    }
}

/// The header and its voxel count.
fn parse_header(bytes: &[u8]) -> Result<(Header, usize), FileError> {
    let header: Header = serde_json::from_slice(bytes)?;
    let voxels = header.validate()?;
    Ok((header, voxels))
}

/// Checks that the file is long enough for the sections its header implies, before any of
/// them is allocated.
fn fits(header: &Header, voxels: usize, len: u64, body_start: u64) -> Result<(), FileError> {
    let (ids, table, error) = section_lengths(header, voxels);
    let padded = |l: u64| SECTION_HEAD as u64 + l.div_ceil(8) * 8;
    let need = padded(ids) + padded(table) + error.map_or(0, padded) + TRAILER as u64;
    if len - body_start < need {
        return Err(FileError::Truncated {
            what: if error.is_some() {
                "the IDS , TABL and ERRV sections the header declares"
            } else {
                "the IDS  and TABL sections the header declares"
            },
            offset: body_start,
            need,
            len: len - body_start,
        });
    }
    Ok(())
}

/// The payload lengths of `IDS `, `TABL` and `ERRV` that a valid header implies.
fn section_lengths(header: &Header, voxels: usize) -> (u64, u64, Option<u64>) {
    let ids = voxels as u64 * header.id_bytes as u64;
    let table = header.clusters * header.modalities.len() as u64 * 2;
    (ids, table, header.error_scale.map(|_| voxels as u64))
}

/// Errors past the header: a structural one may be a corrupt byte (see `settle`); a final one
/// comes after the checksum was verified.
enum SectionError {
    Structural(FileError),
    Final(FileError),
}
use SectionError::{Final, Structural};

impl From<FileError> for SectionError {
    fn from(e: FileError) -> Self {
        Structural(e)
    }
}

fn sections<R: Read>(
    s: &mut Stream<R>,
    (header, voxels): (Header, usize),
    keep: bool,
) -> Result<StreamRead, SectionError> {
    let n = header.modalities.len();
    let k = header.clusters;
    let (ids_len, table_len, _) = section_lengths(&header, voxels);
    let body = s.len - TRAILER as u64;
    let (mut ids, mut table, mut error): (Option<ClusterIds>, Option<Vec<u16>>, Option<Vec<u8>>) =
        (None, None, None);
    let (mut seen_ids, mut seen_table, mut seen_error) = (false, false, false);
    // The first voxel whose ID is not below K (reported after the checksum).
    let mut bad_id: Option<(usize, u32)> = None;
    while s.pos < body {
        let at = s.pos;
        let mut head = [0u8; SECTION_HEAD];
        if body - at < SECTION_HEAD as u64 {
            return Err(Structural(FileError::Truncated {
                what: "a section header",
                offset: at,
                need: SECTION_HEAD as u64,
                len: body - at,
            }));
        }
        s.fill(&mut head, "a section header")?;
        let tag: [u8; 4] = head[..4].try_into().expect("4 bytes");
        let tag_s = String::from_utf8_lossy(&tag).into_owned();
        let sec_err =
            |reason: String| Structural(FileError::Section { tag: tag_s.clone(), offset: at, reason });
        let reserved = u32::from_le_bytes(head[4..8].try_into().expect("4 bytes"));
        let slen = u64::from_le_bytes(head[8..16].try_into().expect("8 bytes"));
        if reserved != 0 {
            return Err(sec_err(format!("reserved field is {reserved}, expected 0")));
        }
        let start = s.pos;
        let padded = match slen.checked_add(7).map(|l| l / 8 * 8) {
            Some(p) if p <= body - start => p,
            _ => return Err(sec_err(format!("declares {slen} bytes but only {} remain", body - start))),
        };
        let expect = |want: u64, what: String| {
            if slen != want {
                Err(sec_err(format!("{slen} bytes, expected {want} ({what})")))
            } else {
                Ok(())
            }
        };
        let dup = |seen: &mut bool| {
            if std::mem::replace(seen, true) { Err(sec_err("appears twice".into())) } else { Ok(()) }
        };
        match tag {
            TAG_IDS => {
                dup(&mut seen_ids)?;
                expect(ids_len, format!("{voxels} voxels × {} bytes", header.id_bytes))?;
                let wide = header.id_bytes == 4;
                let mut out = match (keep, wide) {
                    (false, _) => None,
                    (true, false) => Some(ClusterIds::U16(Vec::with_capacity(voxels))),
                    (true, true) => Some(ClusterIds::U32(Vec::with_capacity(voxels))),
                };
                let mut voxel = 0usize;
                s.chunks(slen, "the IDS section", |c| {
                    let mut check = |id: u32| {
                        if id as u64 >= k && bad_id.is_none() {
                            bad_id = Some((voxel, id));
                        }
                        voxel += 1;
                    };
                    match &mut out {
                        Some(ClusterIds::U16(v)) => {
                            let from = v.len();
                            v.extend(c.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])));
                            v[from..].iter().for_each(|&i| check(i as u32));
                        }
                        Some(ClusterIds::U32(v)) => {
                            let from = v.len();
                            v.extend(c.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])));
                            v[from..].iter().for_each(|&i| check(i));
                        }
                        None if wide => c
                            .chunks_exact(4)
                            .for_each(|b| check(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
                        None => {
                            c.chunks_exact(2).for_each(|b| check(u16::from_le_bytes([b[0], b[1]]) as u32))
                        }
                    }
                    Ok(())
                })?;
                ids = out;
            }
            TAG_TABLE => {
                dup(&mut seen_table)?;
                expect(table_len, format!("{k} clusters × {n} modalities × 2 bytes"))?;
                let mut rows = keep.then(|| Vec::with_capacity((table_len / 2) as usize));
                s.chunks(slen, "the TABL section", |c| {
                    if let Some(r) = &mut rows {
                        r.extend(c.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])));
                    }
                    Ok(())
                })?;
                table = rows;
            }
            TAG_ERROR => {
                dup(&mut seen_error)?;
                if header.error_scale.is_none() {
                    return Err(sec_err("present but the header has no error_scale".into()));
                }
                expect(voxels as u64, format!("{voxels} voxels × 1 byte"))?;
                let mut data = keep.then(|| Vec::with_capacity(voxels));
                s.chunks(slen, "the ERRV section", |c| {
                    if let Some(d) = &mut data {
                        d.extend_from_slice(c);
                    }
                    Ok(())
                })?;
                error = data;
            }
            // Sections of later minor revisions: skipped.
            _ => s.chunks(slen, "a section", |_| Ok(()))?,
        }
        let mut pad = [0u8; 8];
        let p = (padded - slen) as usize;
        s.fill(&mut pad[..p], "a section's padding")?;
        if pad[..p].iter().any(|&b| b != 0) {
            return Err(sec_err("nonzero padding".into()));
        }
    }
    let crc = s.trailer().map_err(Final)?;
    let missing = |tag| Final(FileError::MissingSection { tag });
    if !seen_ids {
        return Err(missing("IDS "));
    }
    if !seen_table {
        return Err(missing("TABL"));
    }
    if header.error_scale.is_some() && !seen_error {
        return Err(missing("ERRV"));
    }
    if let Some((voxel, id)) = bad_id {
        return Err(Final(FileError::IdOutOfRange { voxel, id, clusters: k }));
    }
    let volume = match (ids, table) {
        (Some(ids), Some(rows)) => Some(ClusteredVolume {
            error: header.error_scale.zip(error).map(|(scale, data)| ErrorVolume { scale, data }),
            name: header.name,
            grid: header.grid,
            modalities: header.modalities,
            ids,
            table: ClusterTable { modalities: n, rows },
            provenance: header.provenance,
        }),
        _ => None,
    };
    Ok(StreamRead { volume, crc })
}
