//! Scalar types shared by the formats: bulk strided decoding into typed columns,
//! strided encoding from them, and exact text conversion.

use flow_core::cloud::ColumnData;
use std::fmt::Write as _;

/// The ten scalar types a point-cloud field can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

/// Byte order of binary data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Endian {
    Little,
    Big,
}

impl ScalarType {
    /// Bytes per scalar.
    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::I64 | ScalarType::U64 | ScalarType::F64 => 8,
        }
    }

    /// PCD's `TYPE` letter.
    pub fn pcd_letter(self) -> char {
        match self {
            ScalarType::I8 | ScalarType::I16 | ScalarType::I32 | ScalarType::I64 => 'I',
            ScalarType::U8 | ScalarType::U16 | ScalarType::U32 | ScalarType::U64 => 'U',
            ScalarType::F32 | ScalarType::F64 => 'F',
        }
    }

    /// The type of a PCD `TYPE` letter and `SIZE`, if PCL defines it.
    pub fn from_pcd(letter: &str, size: usize) -> Option<ScalarType> {
        Some(match (letter, size) {
            ("I", 1) => ScalarType::I8,
            ("U", 1) => ScalarType::U8,
            ("I", 2) => ScalarType::I16,
            ("U", 2) => ScalarType::U16,
            ("I", 4) => ScalarType::I32,
            ("U", 4) => ScalarType::U32,
            ("I", 8) => ScalarType::I64,
            ("U", 8) => ScalarType::U64,
            ("F", 4) => ScalarType::F32,
            ("F", 8) => ScalarType::F64,
            _ => return None,
        })
    }

    /// The type of a PLY property type name (both naming styles).
    pub fn from_ply(name: &str) -> Option<ScalarType> {
        Some(match name {
            "char" | "int8" => ScalarType::I8,
            "uchar" | "uint8" => ScalarType::U8,
            "short" | "int16" => ScalarType::I16,
            "ushort" | "uint16" => ScalarType::U16,
            "int" | "int32" => ScalarType::I32,
            "uint" | "uint32" => ScalarType::U32,
            "int64" | "long" => ScalarType::I64,
            "uint64" | "ulong" => ScalarType::U64,
            "float" | "float32" => ScalarType::F32,
            "double" | "float64" => ScalarType::F64,
            _ => return None,
        })
    }

    /// The PLY type name written for this type.
    pub fn ply_name(self) -> &'static str {
        match self {
            ScalarType::I8 => "char",
            ScalarType::U8 => "uchar",
            ScalarType::I16 => "short",
            ScalarType::U16 => "ushort",
            ScalarType::I32 => "int",
            ScalarType::U32 => "uint",
            ScalarType::I64 => "int64",
            ScalarType::U64 => "uint64",
            ScalarType::F32 => "float",
            ScalarType::F64 => "double",
        }
    }

    /// True for `F` types.
    pub fn is_float(self) -> bool {
        matches!(self, ScalarType::F32 | ScalarType::F64)
    }

    /// The type of the values in `data`.
    pub fn of(data: &ColumnData) -> ScalarType {
        match data {
            ColumnData::I8(_) => ScalarType::I8,
            ColumnData::U8(_) => ScalarType::U8,
            ColumnData::I16(_) => ScalarType::I16,
            ColumnData::U16(_) => ScalarType::U16,
            ColumnData::I32(_) => ScalarType::I32,
            ColumnData::U32(_) => ScalarType::U32,
            ColumnData::I64(_) => ScalarType::I64,
            ColumnData::U64(_) => ScalarType::U64,
            ColumnData::F32(_) => ScalarType::F32,
            ColumnData::F64(_) => ScalarType::F64,
        }
    }

    /// An empty column of this type with room for `capacity` scalars.
    pub fn empty_column(self, capacity: usize) -> ColumnData {
        match self {
            ScalarType::I8 => ColumnData::I8(Vec::with_capacity(capacity)),
            ScalarType::U8 => ColumnData::U8(Vec::with_capacity(capacity)),
            ScalarType::I16 => ColumnData::I16(Vec::with_capacity(capacity)),
            ScalarType::U16 => ColumnData::U16(Vec::with_capacity(capacity)),
            ScalarType::I32 => ColumnData::I32(Vec::with_capacity(capacity)),
            ScalarType::U32 => ColumnData::U32(Vec::with_capacity(capacity)),
            ScalarType::I64 => ColumnData::I64(Vec::with_capacity(capacity)),
            ScalarType::U64 => ColumnData::U64(Vec::with_capacity(capacity)),
            ScalarType::F32 => ColumnData::F32(Vec::with_capacity(capacity)),
            ScalarType::F64 => ColumnData::F64(Vec::with_capacity(capacity)),
        }
    }
}

/// A fixed-size number that can be decoded from and encoded to bytes.
pub(crate) trait Scalar: Copy + Default {
    /// Bytes per value.
    const SIZE: usize;
    /// Decodes `SIZE` bytes (a shorter slice gives the default value).
    fn decode(bytes: &[u8], endian: Endian) -> Self;
    /// Encodes into `SIZE` bytes of `out` (a shorter slice is left unchanged).
    fn encode(self, out: &mut [u8], endian: Endian);
    /// The value as `f32` (rounded).
    fn as_f32(self) -> f32;
}

macro_rules! impl_scalar {
    ($($t:ty),*) => {$(
        impl Scalar for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            #[inline(always)]
            fn decode(bytes: &[u8], endian: Endian) -> Self {
                match <[u8; std::mem::size_of::<$t>()]>::try_from(bytes) {
                    Ok(a) => match endian {
                        Endian::Little => <$t>::from_le_bytes(a),
                        Endian::Big => <$t>::from_be_bytes(a),
                    },
                    Err(_) => <$t>::default(),
                }
            }
            #[inline(always)]
            fn encode(self, out: &mut [u8], endian: Endian) {
                let b = match endian {
                    Endian::Little => self.to_le_bytes(),
                    Endian::Big => self.to_be_bytes(),
                };
                if out.len() == b.len() {
                    out.copy_from_slice(&b);
                }
            }
            #[inline(always)]
            fn as_f32(self) -> f32 {
                self as f32
            }
        }
    )*};
}
impl_scalar!(i8, u8, i16, u16, i32, u32, i64, u64, f32, f64);

/// Where a field's values lie in a byte block: `n` records of `stride` bytes, the field
/// at `offset` in each, `count` scalars per record.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Strided {
    pub stride: usize,
    pub offset: usize,
    pub count: usize,
    pub n: usize,
    pub endian: Endian,
}

fn gather_t<T: Scalar>(bytes: &[u8], s: Strided) -> Vec<T> {
    match s.endian {
        Endian::Little => gather_e::<T, false>(bytes, s),
        Endian::Big => gather_e::<T, true>(bytes, s),
    }
}

#[inline(always)]
fn dec<T: Scalar, const BE: bool>(b: &[u8]) -> T {
    T::decode(b, if BE { Endian::Big } else { Endian::Little })
}

/// The strided gather, monomorphised per byte order so the inner loops stay tight.
fn gather_e<T: Scalar, const BE: bool>(bytes: &[u8], s: Strided) -> Vec<T> {
    let width = T::SIZE * s.count;
    if s.stride == 0 || width == 0 || s.offset + width > s.stride {
        return Vec::new();
    }
    let n = s.n.min(bytes.len() / s.stride);
    let body = &bytes[..n * s.stride];
    let mut out = Vec::with_capacity(n * s.count);
    if s.stride == width {
        out.extend(body.chunks_exact(T::SIZE).map(dec::<T, BE>));
    } else if s.count == 1 {
        let (a, b) = (s.offset, s.offset + T::SIZE);
        out.extend(body.chunks_exact(s.stride).map(|r| dec::<T, BE>(&r[a..b])));
    } else {
        for rec in body.chunks_exact(s.stride) {
            let field = &rec[s.offset..s.offset + width];
            out.extend(field.chunks_exact(T::SIZE).map(dec::<T, BE>));
        }
    }
    out
}

/// One coordinate's field: its bytes, type and place.
#[derive(Clone, Copy)]
pub(crate) struct CoordSrc<'a> {
    pub bytes: &'a [u8],
    pub ty: ScalarType,
    pub s: Strided,
}

/// Decodes `x`, `y`, `z` straight into points (one pass when all three are `F 4`
/// little endian, else one pass per coordinate), without temporary columns.
pub(crate) fn gather_points<'a>(src: [CoordSrc<'a>; 3]) -> Vec<[f32; 3]> {
    let n = src
        .iter()
        .map(|c| {
            c.bytes
                .len()
                .checked_div(c.s.stride)
                .map_or(0, |m| m.min(c.s.n))
        })
        .min()
        .unwrap_or(0);
    let fast = src.iter().all(|c| {
        c.ty == ScalarType::F32 && c.s.endian == Endian::Little && c.s.offset + 4 <= c.s.stride
    });
    if fast {
        let rows = |c: CoordSrc<'a>| c.bytes[..n * c.s.stride].chunks_exact(c.s.stride);
        let f = |r: &[u8], o: usize| dec::<f32, false>(&r[o..o + 4]);
        let (ox, oy, oz) = (src[0].s.offset, src[1].s.offset, src[2].s.offset);
        return rows(src[0])
            .zip(rows(src[1]))
            .zip(rows(src[2]))
            .map(|((x, y), z)| [f(x, ox), f(y, oy), f(z, oz)])
            .collect();
    }
    let mut points = vec![[0.0f32; 3]; n];
    for (k, c) in src.iter().enumerate() {
        fill_coord(&mut points, k, c);
    }
    points
}

fn fill_coord(points: &mut [[f32; 3]], k: usize, c: &CoordSrc<'_>) {
    fn fill<T: Scalar>(points: &mut [[f32; 3]], k: usize, c: &CoordSrc<'_>) {
        let (a, b) = (c.s.offset, c.s.offset + T::SIZE);
        if c.s.stride == 0 || b > c.s.stride {
            return;
        }
        for (p, r) in points.iter_mut().zip(c.bytes.chunks_exact(c.s.stride)) {
            p[k] = T::decode(&r[a..b], c.s.endian).as_f32();
        }
    }
    match c.ty {
        ScalarType::I8 => fill::<i8>(points, k, c),
        ScalarType::U8 => fill::<u8>(points, k, c),
        ScalarType::I16 => fill::<i16>(points, k, c),
        ScalarType::U16 => fill::<u16>(points, k, c),
        ScalarType::I32 => fill::<i32>(points, k, c),
        ScalarType::U32 => fill::<u32>(points, k, c),
        ScalarType::I64 => fill::<i64>(points, k, c),
        ScalarType::U64 => fill::<u64>(points, k, c),
        ScalarType::F32 => fill::<f32>(points, k, c),
        ScalarType::F64 => fill::<f64>(points, k, c),
    }
}

/// Decodes one field of type `ty` from `bytes` (which the caller has checked holds
/// `n × stride` bytes).
pub(crate) fn gather(ty: ScalarType, bytes: &[u8], s: Strided) -> ColumnData {
    match ty {
        ScalarType::I8 => ColumnData::I8(gather_t(bytes, s)),
        ScalarType::U8 => ColumnData::U8(gather_t(bytes, s)),
        ScalarType::I16 => ColumnData::I16(gather_t(bytes, s)),
        ScalarType::U16 => ColumnData::U16(gather_t(bytes, s)),
        ScalarType::I32 => ColumnData::I32(gather_t(bytes, s)),
        ScalarType::U32 => ColumnData::U32(gather_t(bytes, s)),
        ScalarType::I64 => ColumnData::I64(gather_t(bytes, s)),
        ScalarType::U64 => ColumnData::U64(gather_t(bytes, s)),
        ScalarType::F32 => ColumnData::F32(gather_t(bytes, s)),
        ScalarType::F64 => ColumnData::F64(gather_t(bytes, s)),
    }
}

/// Encodes `values` (point-major, `s.count` per record) into `buf` at the places `s`
/// describes.
pub(crate) fn scatter<T: Scalar>(buf: &mut [u8], s: Strided, values: impl Iterator<Item = T>) {
    if s.stride == 0 {
        return;
    }
    let width = T::SIZE * s.count;
    let mut values = values;
    for rec in buf.chunks_exact_mut(s.stride).take(s.n) {
        let Some(field) = rec.get_mut(s.offset..s.offset + width) else {
            return;
        };
        for slot in field.chunks_exact_mut(T::SIZE) {
            match values.next() {
                Some(v) => v.encode(slot, s.endian),
                None => return,
            }
        }
    }
}

/// Encodes a typed column into `buf`.
pub(crate) fn scatter_column(buf: &mut [u8], s: Strided, data: &ColumnData) {
    match data {
        ColumnData::I8(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::U8(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::I16(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::U16(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::I32(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::U32(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::I64(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::U64(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::F32(v) => scatter(buf, s, v.iter().copied()),
        ColumnData::F64(v) => scatter(buf, s, v.iter().copied()),
    }
}

/// Parses an integer token; accepts an integral decimal such as `3.0` too.
fn parse_int<T: TryFrom<i128> + std::str::FromStr>(tok: &str) -> Option<T> {
    if let Ok(v) = tok.parse::<T>() {
        return Some(v);
    }
    let f = tok.parse::<f64>().ok()?;
    if f.fract() != 0.0 || !f.is_finite() || f.abs() > 1.9e19 {
        return None;
    }
    T::try_from(f as i128).ok()
}

/// Parses a token as a packed colour held in a float field: an unsigned integer is the
/// colour's bits (as PCL writes `rgb` in ASCII); anything else is the float itself.
fn parse_packed_f32(tok: &str) -> Option<f32> {
    if !tok.is_empty() && tok.bytes().all(|b| b.is_ascii_digit()) {
        return tok.parse::<u32>().ok().map(f32::from_bits);
    }
    tok.parse::<f32>().ok()
}

/// Appends the value of `tok` to `col`; `packed` marks a float field holding colour bits.
/// Returns false when the token is not a number of the column's type.
pub(crate) fn push_token(col: &mut ColumnData, tok: &str, packed: bool) -> bool {
    fn push<T>(v: &mut Vec<T>, x: Option<T>) -> bool {
        x.map(|x| v.push(x)).is_some()
    }
    match col {
        ColumnData::I8(v) => push(v, parse_int(tok)),
        ColumnData::U8(v) => push(v, parse_int(tok)),
        ColumnData::I16(v) => push(v, parse_int(tok)),
        ColumnData::U16(v) => push(v, parse_int(tok)),
        ColumnData::I32(v) => push(v, parse_int(tok)),
        ColumnData::U32(v) => push(v, parse_int(tok)),
        ColumnData::I64(v) => push(v, parse_int(tok)),
        ColumnData::U64(v) => push(v, parse_int(tok)),
        ColumnData::F32(v) if packed => push(v, parse_packed_f32(tok)),
        ColumnData::F32(v) => push(v, tok.parse().ok()),
        ColumnData::F64(v) => push(v, tok.parse().ok()),
    }
}

/// Writes `v` so that parsing the text gives back the same `f32` (NaN as `nan`).
pub(crate) fn fmt_f32(out: &mut String, v: f32) {
    if v.is_nan() {
        out.push_str("nan");
    } else if v != 0.0 && v.is_finite() && !(1e-5..1e16).contains(&v.abs()) {
        let _ = write!(out, "{v:e}");
    } else {
        let _ = write!(out, "{v}");
    }
}

/// Writes `v` so that parsing the text gives back the same `f64` (NaN as `nan`).
pub(crate) fn fmt_f64(out: &mut String, v: f64) {
    if v.is_nan() {
        out.push_str("nan");
    } else if v != 0.0 && v.is_finite() && !(1e-5..1e16).contains(&v.abs()) {
        let _ = write!(out, "{v:e}");
    } else {
        let _ = write!(out, "{v}");
    }
}

/// Writes scalar `i` of `data` as text.
pub(crate) fn fmt_scalar(out: &mut String, data: &ColumnData, i: usize) {
    let _ = match data {
        ColumnData::I8(v) => write!(out, "{}", v[i]),
        ColumnData::U8(v) => write!(out, "{}", v[i]),
        ColumnData::I16(v) => write!(out, "{}", v[i]),
        ColumnData::U16(v) => write!(out, "{}", v[i]),
        ColumnData::I32(v) => write!(out, "{}", v[i]),
        ColumnData::U32(v) => write!(out, "{}", v[i]),
        ColumnData::I64(v) => write!(out, "{}", v[i]),
        ColumnData::U64(v) => write!(out, "{}", v[i]),
        ColumnData::F32(v) => {
            fmt_f32(out, v[i]);
            Ok(())
        }
        ColumnData::F64(v) => {
            fmt_f64(out, v[i]);
            Ok(())
        }
    };
}

/// Converts a column to `f32` values (moves an `F32` column without copying).
pub(crate) fn to_f32(data: ColumnData) -> Vec<f32> {
    match data {
        ColumnData::F32(v) => v,
        ColumnData::I8(v) => v.into_iter().map(f32::from).collect(),
        ColumnData::U8(v) => v.into_iter().map(f32::from).collect(),
        ColumnData::I16(v) => v.into_iter().map(f32::from).collect(),
        ColumnData::U16(v) => v.into_iter().map(f32::from).collect(),
        ColumnData::I32(v) => v.into_iter().map(|x| x as f32).collect(),
        ColumnData::U32(v) => v.into_iter().map(|x| x as f32).collect(),
        ColumnData::I64(v) => v.into_iter().map(|x| x as f32).collect(),
        ColumnData::U64(v) => v.into_iter().map(|x| x as f32).collect(),
        ColumnData::F64(v) => v.into_iter().map(|x| x as f32).collect(),
    }
}

/// Converts a 4-byte column to its raw bits (packed colours).
pub(crate) fn to_bits32(data: ColumnData) -> Option<Vec<u32>> {
    match data {
        ColumnData::U32(v) => Some(v),
        ColumnData::F32(v) => Some(v.into_iter().map(f32::to_bits).collect()),
        ColumnData::I32(v) => Some(v.into_iter().map(|x| x as u32).collect()),
        _ => None,
    }
}

/// Converts a column to `i32` labels (32-bit unsigned values keep their bits).
pub(crate) fn to_i32(data: ColumnData) -> Vec<i32> {
    match data {
        ColumnData::I32(v) => v,
        ColumnData::U32(v) => v.into_iter().map(|x| x as i32).collect(),
        ColumnData::I8(v) => v.into_iter().map(i32::from).collect(),
        ColumnData::U8(v) => v.into_iter().map(i32::from).collect(),
        ColumnData::I16(v) => v.into_iter().map(i32::from).collect(),
        ColumnData::U16(v) => v.into_iter().map(i32::from).collect(),
        ColumnData::I64(v) => v.into_iter().map(|x| x as i32).collect(),
        ColumnData::U64(v) => v.into_iter().map(|x| x as i32).collect(),
        ColumnData::F32(v) => v.into_iter().map(|x| x as i32).collect(),
        ColumnData::F64(v) => v.into_iter().map(|x| x as i32).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_floats_round_trip_exactly() {
        for v in [
            0.1f32,
            -3.4028235e38,
            1.0e-45,
            1.175_494_4e-38,
            123456.79,
            0.0,
            -0.0,
            f32::INFINITY,
        ] {
            let mut s = String::new();
            fmt_f32(&mut s, v);
            assert_eq!(s.parse::<f32>().unwrap().to_bits(), v.to_bits(), "{s}");
        }
        let mut s = String::new();
        fmt_f64(&mut s, f64::NAN);
        assert_eq!(s, "nan");
    }

    #[test]
    fn integer_tokens_accept_integral_decimals_only() {
        let mut c = ColumnData::U8(vec![]);
        assert!(push_token(&mut c, "7", false));
        assert!(push_token(&mut c, "8.0", false));
        assert!(!push_token(&mut c, "8.5", false));
        assert!(!push_token(&mut c, "300", false));
        assert_eq!(c, ColumnData::U8(vec![7, 8]));
    }

    #[test]
    fn packed_colour_tokens_are_bits() {
        let mut c = ColumnData::F32(vec![]);
        assert!(push_token(&mut c, "4278190335", true));
        let ColumnData::F32(v) = c else { panic!() };
        assert_eq!(v[0].to_bits(), 4278190335);
    }
}
