//! Test-only helper of the header parsers' property tests (NRRD, MetaImage): a header text
//! mutated byte by byte.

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
