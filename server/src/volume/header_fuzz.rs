//! Test-only helpers of the readers' property tests (NRRD, MetaImage, DICOM): a header text
//! mutated byte by byte, and a whole file's bytes mutated and cut.

/// `base` with each `(position, op, byte)` applied in turn: op % 3 = 0 overwrites the byte at
/// `position % len`, 1 removes it, 2 inserts `byte` there.
pub fn mutate(base: &str, ops: &[(usize, u8, u8)]) -> String {
    let mut b = base.as_bytes().to_vec();
    for &(pos, op, v) in ops {
        if b.is_empty() {
            break;
        }
        let i = pos % b.len();
        match op % 3 {
            0 => b[i] = v,
            1 => {
                b.remove(i);
            }
            _ => b.insert(i, v),
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

/// `bytes` with each `(position, op, byte)` applied in turn: op % 4 = 0 overwrites the byte at
/// `position % len`, 1 removes it, 2 inserts `byte` there, 3 cuts the file there.
pub fn mutate_bytes(bytes: &mut Vec<u8>, ops: &[(usize, u8, u8)]) {
    for &(pos, op, v) in ops {
        if bytes.is_empty() {
            break;
        }
        let i = pos % bytes.len();
        match op % 4 {
            0 => bytes[i] = v,
            1 => {
                bytes.remove(i);
            }
            2 => bytes.insert(i, v),
            _ => bytes.truncate(i),
        }
    }
}
