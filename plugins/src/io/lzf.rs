//! LZF as PCL's `binary_compressed` uses it: a safe, bounded decompressor and a
//! compressor that never fails (incompressible data becomes literal runs).
//!
//! The compressor favours speed (4-byte minimum matches, faster stepping through
//! incompressible runs); its output is standard LZF that PCL's `lzfDecompress` reads.

/// Why a stream could not be decompressed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct LzfError {
    /// Offset in the compressed stream where decoding stopped.
    pub at: usize,
    /// What was wrong.
    pub what: &'static str,
}

/// Decompresses `input`, which must expand to exactly `out_len` bytes.
pub(crate) fn decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>, LzfError> {
    let mut out: Vec<u8> = Vec::with_capacity(out_len);
    let mut i = 0;
    let err = |at, what| Err(LzfError { at, what });
    while i < input.len() {
        let start = i;
        let ctrl = usize::from(input[i]);
        i += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let Some(lit) = input.get(i..i + len) else {
                return err(start, "literal run past the end of the compressed data");
            };
            if out.len() + len > out_len {
                return err(start, "data expands past the uncompressed size");
            }
            out.extend_from_slice(lit);
            i += len;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            let Some(&b) = input.get(i) else {
                return err(start, "back-reference cut off");
            };
            len += usize::from(b);
            i += 1;
        }
        len += 2;
        let Some(&b) = input.get(i) else {
            return err(start, "back-reference cut off");
        };
        i += 1;
        let off = ((ctrl & 0x1f) << 8) + usize::from(b) + 1;
        if off > out.len() {
            return err(start, "back-reference before the start of the data");
        }
        if out.len() + len > out_len {
            return err(start, "data expands past the uncompressed size");
        }
        copy_back(&mut out, off, len);
    }
    if out.len() != out_len {
        return err(
            input.len(),
            "data expands to fewer bytes than the uncompressed size",
        );
    }
    Ok(out)
}

/// Appends `len` bytes copied from `off` bytes back, overlapping allowed.
fn copy_back(out: &mut Vec<u8>, off: usize, len: usize) {
    let start = out.len() - off;
    let mut left = len;
    while left > 0 {
        let chunk = left.min(out.len() - start);
        out.extend_from_within(start..start + chunk);
        left -= chunk;
    }
}

/// Appends the LZF stream of `data` to `out` (reserving the worst case first, so the
/// output never moves while it grows).
pub(crate) fn compress_into(data: &[u8], out: &mut Vec<u8>) {
    out.reserve(data.len() + data.len() / 32 + 16);
    compress_one(data, out);
}

/// Compresses `data` into one LZF stream.
#[cfg(test)]
pub(crate) fn compress(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    compress_into(data, &mut out);
    out
}

const HLOG: u32 = 13;
const MAX_OFF: usize = 1 << 13;
const MAX_REF: usize = 264;

#[inline(always)]
fn load_u32(data: &[u8], i: usize) -> u32 {
    data.get(i..i + 4)
        .and_then(|b| b.try_into().ok())
        .map_or(0, u32::from_le_bytes)
}

#[inline(always)]
fn hash4(v: u32) -> usize {
    (v.wrapping_mul(2_654_435_761) >> (32 - HLOG)) as usize & (TABLE - 1)
}

/// Length of the common prefix of `data[a..]` and `data[b..]` (`a < b`), at most `max`.
#[inline(always)]
fn match_len(data: &[u8], a: usize, b: usize, max: usize) -> usize {
    let mut len = 0;
    while len + 8 <= max {
        let x = data
            .get(a + len..a + len + 8)
            .and_then(|s| s.try_into().ok())
            .map_or(0, u64::from_le_bytes);
        let y = data
            .get(b + len..b + len + 8)
            .and_then(|s| s.try_into().ok())
            .map_or(1, u64::from_le_bytes);
        let d = x ^ y;
        if d != 0 {
            return len + (d.trailing_zeros() / 8) as usize;
        }
        len += 8;
    }
    while len < max && data.get(a + len) == data.get(b + len) {
        len += 1;
    }
    len
}

/// Appends `lit` as literal runs of at most 32 bytes.
fn emit_literals(out: &mut Vec<u8>, lit: &[u8]) {
    for run in lit.chunks(32) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
}

/// Appends a back-reference of `len` (3..=264) bytes from `off + 1` bytes back.
fn emit_ref(out: &mut Vec<u8>, off: usize, len: usize) {
    let l = len - 2;
    let hi = (off >> 8) as u8;
    if l < 7 {
        out.push(hi | (l as u8) << 5);
    } else {
        out.push(hi | 7 << 5);
        out.push((l - 7) as u8);
    }
    out.push(off as u8);
}

const TABLE: usize = 1 << HLOG;
/// Matches at least this long reset the stepping (short ones are worth little).
const LONG: usize = 8;

/// Scans from `i` for the next position whose 4 bytes were last seen at most
/// `MAX_OFF` bytes back; returns it and the earlier position. Kept small so that the
/// hot loop lives in registers.
#[inline(never)]
fn next_match(
    data: &[u8],
    table: &mut [u32; TABLE],
    mut i: usize,
    quiet: usize,
) -> Option<(usize, usize)> {
    while i + 4 <= data.len() {
        let v = load_u32(data, i);
        let h = hash4(v);
        let r = table[h] as usize;
        table[h] = i as u32;
        // Branch-free test: whether a slot is stale is as unpredictable as a coin toss.
        let off = i.wrapping_sub(r).wrapping_sub(1);
        if (off < MAX_OFF) & (load_u32(data, r) == v) {
            return Some((i, r));
        }
        i += 1 + ((i - quiet) >> 10).min(7);
    }
    None
}

/// One LZF stream for `data`: greedy matching on a 4-byte hash (a 3-byte match saves
/// nothing once the literal run it splits is counted), stepping faster (up to 8 bytes)
/// through data where no match of `LONG` bytes was found for a while, as LZ4 does.
/// On PCL's organized scans this is within 1 % of PCL's size; noisy data is stored
/// nearly as is, at memory speed.
fn compress_one(data: &[u8], out: &mut Vec<u8>) {
    let n = data.len();
    let mut table = Box::new([0u32; TABLE]);
    let (mut lit, mut from, mut quiet) = (0usize, 0usize, 0usize);
    while let Some((i, r)) = next_match(data, &mut table, from, quiet) {
        let len = 4 + match_len(data, r + 4, i + 4, (n - i).min(MAX_REF) - 4);
        emit_literals(out, &data[lit..i]);
        emit_ref(out, i - r - 1, len);
        lit = i + len;
        from = lit;
        if len >= LONG {
            quiet = lit;
        }
        for j in [lit - 2, lit - 1] {
            if j + 4 <= n {
                table[hash4(load_u32(data, j))] = j as u32;
            }
        }
    }
    emit_literals(out, &data[lit..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_compressible_incompressible_and_tiny() {
        let mut noise = Vec::new();
        let mut x = 12345u32;
        for _ in 0..5000 {
            x = x.wrapping_mul(1664525).wrapping_add(1013904223);
            noise.push((x >> 24) as u8);
        }
        let runs: Vec<u8> = (0..100_000u32).map(|i| (i / 1000) as u8).collect();
        for data in [vec![], vec![7u8], vec![1, 2], noise, runs] {
            let c = compress(&data);
            assert_eq!(decompress(&c, data.len()).unwrap(), data);
        }
    }

    #[test]
    fn large_inputs_round_trip() {
        let data: Vec<u8> = (0..(5u32 << 20))
            .map(|i| (i % 251) as u8 ^ (i >> 16) as u8)
            .collect();
        let c = compress(&data);
        assert_eq!(decompress(&c, data.len()).unwrap(), data);
    }

    #[test]
    fn compatible_with_the_reference_lzf_crate() {
        let data: Vec<u8> = (0..300_000u32)
            .flat_map(|i| ((i / 7) as f32 * 0.01).to_le_bytes())
            .collect();
        let ours = compress(&data);
        assert!(ours.len() < data.len());
        assert_eq!(::lzf::decompress(&ours, data.len()).unwrap(), data);
        let theirs = ::lzf::compress(&data).unwrap();
        assert_eq!(decompress(&theirs, data.len()).unwrap(), data);
    }

    #[test]
    fn corrupt_streams_are_errors() {
        assert!(decompress(&[5, 1, 2], 6).is_err());
        assert!(decompress(&[0x20, 0], 3).is_err());
        assert!(decompress(&[0, 1, 0xe0], 300).is_err());
        assert!(decompress(&[0, 1, 0x20, 0], 2).is_err());
        assert!(decompress(&[0, 1], 2).is_err());
        assert_eq!(decompress(&[0, 1, 0x20, 0], 4).unwrap(), vec![1, 1, 1, 1]);
    }
}
