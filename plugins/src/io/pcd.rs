//! PCD (PCL's Point Cloud Data) v0.5–v0.7: reader and writer for `DATA ascii`,
//! `binary` and `binary_compressed`.
//!
//! Every PCL field type (`F 4/8`, `I`/`U` `1/2/4/8`), `COUNT > 1`, `_` padding fields,
//! packed `rgb`/`rgba`, organized clouds and `VIEWPOINT` are supported. Fields map to
//! [`PointCloud`] attributes by name (`x y z`, `normal_x/y/z`, `curvature`,
//! `intensity`, `rgb`/`rgba`, `label`); every other field is kept as a typed extra
//! column and written back unchanged.
//!
//! `binary_compressed` follows PCL exactly: `u32` compressed size, `u32` uncompressed
//! size, then the LZF-compressed data laid out field by field (all values of the first
//! field, then all of the second, ...), padding fields `_` left out.

use super::attrs::{self, Attr, OutField, RawField, Style};
use super::scalar::{self, CoordSrc, Endian, ScalarType, Strided};
use super::{At, IoError, atomic, buffer, lzf};
use flow_core::cloud::{PointCloud, Viewpoint};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// The `DATA` encoding of a PCD file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum PcdData {
    /// Text, one point per line.
    Ascii,
    /// Little-endian records, one per point (the default: fastest).
    #[default]
    Binary,
    /// LZF-compressed, field by field (PCL's layout).
    BinaryCompressed,
}

impl PcdData {
    /// The word used on the `DATA` line.
    pub fn as_str(self) -> &'static str {
        match self {
            PcdData::Ascii => "ascii",
            PcdData::Binary => "binary",
            PcdData::BinaryCompressed => "binary_compressed",
        }
    }
}

impl fmt::Display for PcdData {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for PcdData {
    type Err = String;

    /// Parses `ascii`, `binary` or `binary_compressed`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ascii" => Ok(PcdData::Ascii),
            "binary" => Ok(PcdData::Binary),
            "binary_compressed" => Ok(PcdData::BinaryCompressed),
            _ => Err(format!(
                "unknown PCD data kind `{s}`: expected ascii, binary or binary_compressed"
            )),
        }
    }
}

/// Reads a PCD file (the encoding is detected from its header).
///
/// `DATA binary` is read in slices of about `SLICE_BYTES` (1 MiB), each decoded as it comes,
/// so a large file costs its cloud and not its bytes besides; other encodings, and any
/// header this reader rejects, go through the whole-file reader, which gives the error.
pub fn read_pcd(path: &Path) -> Result<PointCloud, IoError> {
    let name = path.display().to_string();
    match read_binary_sliced(path, &name)? {
        Some(cloud) => Ok(cloud),
        None => buffer::with_file(path, |bytes| parse_pcd(bytes, &name)),
    }
}

/// Bytes of a binary body read and decoded at a time by [`read_pcd`].
const SLICE_BYTES: usize = 1 << 20;

/// Bytes read to find the header (longer headers take the whole-file path); also what
/// [`super::read_cloud`] reads to tell the format.
pub(crate) const HEAD_BYTES: u64 = 64 << 10;

/// [`read_pcd`] for `DATA binary`: `None` when the file is not binary PCD with a header
/// that parses within [`HEAD_BYTES`].
fn read_binary_sliced(path: &Path, name: &str) -> Result<Option<PointCloud>, IoError> {
    use std::io::Read as _;
    let os = |e| IoError::os(path, e);
    let mut file = std::fs::File::open(path).map_err(os)?;
    let mut body = Vec::new();
    (&mut file)
        .take(HEAD_BYTES)
        .read_to_end(&mut body)
        .map_err(os)?;
    let Ok(h) = parse_header(&body, name) else {
        return Ok(None);
    };
    if h.data != PcdData::Binary {
        return Ok(None);
    }
    let row = record_size(&h, name)?;
    if row == 0 {
        return Ok(None);
    }
    let len = file.metadata().map_err(os)?.len();
    let avail = usize::try_from(len)
        .unwrap_or(usize::MAX)
        .saturating_sub(h.data_offset);
    needed(&h, row, avail, "DATA binary", name)?;
    body.drain(..h.data_offset.min(body.len()));
    let per_slice = (SLICE_BYTES / row.max(1)).max(1);
    let mut points: Option<Vec<[f32; 3]>> = None;
    let mut fields: Vec<RawField> = Vec::new();
    let mut done = 0;
    loop {
        let n = per_slice.min(h.points - done);
        let want = n * row;
        if body.len() < want {
            let more = (want - body.len()) as u64;
            (&mut file).take(more).read_to_end(&mut body).map_err(os)?;
        }
        if body.len() < want {
            // Cut short while read: the same error as a file cut short before.
            needed(&h, row, done * row + body.len(), "DATA binary", name)?;
        }
        let slice = Header {
            points: n,
            data_offset: 0,
            ..h.clone()
        };
        let (p, f) = decode_binary(&slice, &body, name)?;
        if done == 0 {
            let rest = h.points - n;
            points = p.map(|mut p| {
                p.reserve_exact(rest);
                p
            });
            fields = f;
            for field in &mut fields {
                field.data.reserve(rest * field.count);
            }
        } else {
            if let (Some(all), Some(p)) = (&mut points, p) {
                all.extend_from_slice(&p);
            }
            for (all, part) in fields.iter_mut().zip(&f) {
                all.data.append(&part.data);
            }
        }
        body.drain(..want);
        done += n;
        if done >= h.points {
            break;
        }
    }
    attrs::assemble(
        points,
        fields,
        h.width,
        h.height,
        h.viewpoint,
        name,
        Attr::from_pcd_name,
    )
    .map(Some)
}

/// Parses PCD bytes; `name` is used in error messages.
pub fn parse_pcd(bytes: &[u8], name: &str) -> Result<PointCloud, IoError> {
    if bytes.is_empty() {
        return Err(IoError::malformed(name, At::File, "empty file"));
    }
    let header = parse_header(bytes, name)?;
    let (points, fields) = match header.data {
        PcdData::Ascii => (None, decode_ascii(&header, bytes, name)?),
        PcdData::Binary => decode_binary(&header, bytes, name)?,
        PcdData::BinaryCompressed => decode_compressed(&header, bytes, name)?,
    };
    attrs::assemble(
        points,
        fields,
        header.width,
        header.height,
        header.viewpoint,
        name,
        Attr::from_pcd_name,
    )
}

/// Writes `cloud` to `path` atomically (temporary file in the same directory, then
/// rename) with the given encoding.
pub fn write_pcd(path: &Path, cloud: &PointCloud, data: PcdData) -> Result<(), IoError> {
    cloud
        .check_consistent()
        .map_err(|m| IoError::unsupported(&path.display().to_string(), m))?;
    buffer::with_buffer(|buf| {
        encode_into(cloud, data, buf);
        atomic::write_atomic(path, buf)
    })
}

/// Encodes `cloud` as a PCD v0.7 file that PCL and Open3D read.
///
/// Colour is written as `rgb` (`F 4` in binary, `U 4` in ASCII). Attributes whose
/// length differs from the point count are left out, and a `width × height` that does
/// not match the point count is written as unorganized (use [`write_pcd`] or
/// [`PointCloud::check_consistent`] to get an error instead). `binary_compressed` data
/// over 4 GiB, which PCD cannot describe, is written as `binary`.
pub fn encode_pcd(cloud: &PointCloud, data: PcdData) -> Vec<u8> {
    let mut out = Vec::new();
    encode_into(cloud, data, &mut out);
    out
}

/// [`encode_pcd`] appending to `out`.
fn encode_into(cloud: &PointCloud, data: PcdData, out: &mut Vec<u8>) {
    let style = match data {
        PcdData::Ascii => Style::Text,
        _ => Style::PcdBinary,
    };
    let fields = attrs::layout(cloud, style);
    let n = cloud.points.len();
    let row: usize = fields.iter().map(|f| f.ty.size() * f.count).sum();
    let data = match data {
        PcdData::BinaryCompressed if u32::try_from(n.saturating_mul(row)).is_err() => {
            PcdData::Binary
        }
        d => d,
    };
    out.extend_from_slice(header_text(cloud, &fields, data).as_bytes());
    match data {
        PcdData::Ascii => {
            let mut text = String::with_capacity(n * fields.len() * 10);
            attrs::encode_text(&fields, cloud, ' ', &mut text);
            out.extend_from_slice(text.as_bytes());
        }
        PcdData::Binary => attrs::encode_rows(&fields, cloud, out),
        PcdData::BinaryCompressed => {
            let columns = encode_columns(&fields, cloud);
            let sizes = out.len();
            out.extend_from_slice(&[0; 8]);
            lzf::compress_into(&columns, out);
            let packed = (out.len() - sizes - 8) as u32;
            out[sizes..sizes + 4].copy_from_slice(&packed.to_le_bytes());
            out[sizes + 4..sizes + 8].copy_from_slice(&(columns.len() as u32).to_le_bytes());
        }
    }
}

fn header_text(cloud: &PointCloud, fields: &[OutField<'_>], data: PcdData) -> String {
    let n = cloud.points.len();
    let (width, height) = match cloud.width.checked_mul(cloud.height) {
        Some(m) if m == n => (cloud.width, cloud.height),
        _ => (n, 1),
    };
    let join =
        |f: &dyn Fn(&OutField<'_>) -> String| fields.iter().map(f).collect::<Vec<_>>().join(" ");
    let mut vp = String::new();
    let v = &cloud.viewpoint;
    for (i, x) in v.origin.iter().chain(&v.orientation).enumerate() {
        if i > 0 {
            vp.push(' ');
        }
        scalar::fmt_f32(&mut vp, *x);
    }
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\n\
         TYPE {}\nCOUNT {}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT {vp}\nPOINTS {n}\n\
         DATA {data}\n",
        join(&|f| f.name.to_string()),
        join(&|f| f.ty.size().to_string()),
        join(&|f| f.ty.pcd_letter().to_string()),
        join(&|f| f.count.to_string()),
    )
}

/// PCL's compressed layout before LZF: each field's values contiguous, in field order.
fn encode_columns(fields: &[OutField<'_>], cloud: &PointCloud) -> Vec<u8> {
    let n = cloud.points.len();
    let row: usize = fields.iter().map(|f| f.ty.size() * f.count).sum();
    let mut buf = vec![0u8; n * row];
    let mut start = 0;
    for f in fields {
        let width = f.ty.size() * f.count;
        let block = &mut buf[start..start + n * width];
        let s = Strided {
            stride: width,
            offset: 0,
            count: f.count,
            n,
            endian: Endian::Little,
        };
        attrs::scatter_field(block, s, f, cloud);
        start += n * width;
    }
    buf
}

/// One `FIELDS` entry with its type and count.
#[derive(Clone, Debug)]
struct FieldSpec {
    name: String,
    ty: ScalarType,
    count: usize,
}

impl FieldSpec {
    fn width(&self) -> usize {
        self.ty.size() * self.count
    }

    fn is_padding(&self) -> bool {
        self.name == "_"
    }
}

/// A parsed and checked PCD header.
#[derive(Clone, Debug)]
struct Header {
    fields: Vec<FieldSpec>,
    width: usize,
    height: usize,
    points: usize,
    viewpoint: Viewpoint,
    data: PcdData,
    /// Byte offset of the first data byte.
    data_offset: usize,
    /// Line number of the `DATA` line.
    data_line: usize,
}

/// Header values as found, each with its line number.
#[derive(Default)]
struct RawHeader {
    fields: Option<(usize, Vec<String>)>,
    sizes: Option<(usize, Vec<usize>)>,
    types: Option<(usize, Vec<String>)>,
    counts: Option<(usize, Vec<usize>)>,
    width: Option<(usize, usize)>,
    height: Option<(usize, usize)>,
    points: Option<(usize, usize)>,
    viewpoint: Option<Viewpoint>,
}

fn parse_header(bytes: &[u8], file: &str) -> Result<Header, IoError> {
    let mut raw = RawHeader::default();
    let mut pos = 0;
    let mut line_no = 0;
    while pos < bytes.len() {
        line_no += 1;
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let next = (end + 1).min(bytes.len());
        let line = std::str::from_utf8(&bytes[pos..end]).map_err(|_| {
            IoError::malformed(
                file,
                At::Line(line_no),
                "header line is not text: not a PCD file",
            )
        })?;
        pos = next;
        let mut toks = line.split_ascii_whitespace();
        let Some(key) = toks.next() else { continue };
        if key.starts_with('#') {
            continue;
        }
        let vals: Vec<&str> = toks.collect();
        let err = |m: String| IoError::malformed(file, At::Line(line_no), m);
        if key == "DATA" {
            let kind = vals.first().copied().unwrap_or("");
            let data = kind.parse::<PcdData>().map_err(err)?;
            return finish_header(raw, data, next, line_no, file);
        }
        header_line(&mut raw, key, &vals, line_no).map_err(err)?;
    }
    let what = if raw.fields.is_none() {
        "not a PCD file: no FIELDS and no DATA line"
    } else {
        "truncated header: no DATA line"
    };
    Err(IoError::malformed(file, At::Line(line_no), what))
}

fn numbers<T: FromStr>(key: &str, vals: &[&str]) -> Result<Vec<T>, String> {
    vals.iter()
        .map(|v| {
            v.parse::<T>()
                .map_err(|_| format!("{key}: `{v}` is not a valid number"))
        })
        .collect()
}

fn one_number(key: &str, vals: &[&str]) -> Result<usize, String> {
    match vals {
        [v] => v
            .parse()
            .map_err(|_| format!("{key}: `{v}` is not a non-negative integer")),
        _ => Err(format!("{key} needs one value, found {}", vals.len())),
    }
}

fn header_line(raw: &mut RawHeader, key: &str, vals: &[&str], line: usize) -> Result<(), String> {
    let owned = || vals.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    match key {
        "VERSION" => {}
        "FIELDS" | "COLUMNS" if vals.is_empty() => return Err(format!("{key} lists no field")),
        "FIELDS" | "COLUMNS" => raw.fields = Some((line, owned())),
        "SIZE" => raw.sizes = Some((line, numbers(key, vals)?)),
        "TYPE" => raw.types = Some((line, owned())),
        "COUNT" => raw.counts = Some((line, numbers(key, vals)?)),
        "WIDTH" => raw.width = Some((line, one_number(key, vals)?)),
        "HEIGHT" => raw.height = Some((line, one_number(key, vals)?)),
        "POINTS" => raw.points = Some((line, one_number(key, vals)?)),
        "VIEWPOINT" => raw.viewpoint = Some(viewpoint(vals)?),
        _ => {
            return Err(format!(
                "unknown header keyword `{key}`: expected VERSION, FIELDS, SIZE, TYPE, \
                 COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS or DATA"
            ));
        }
    }
    Ok(())
}

fn viewpoint(vals: &[&str]) -> Result<Viewpoint, String> {
    let v: Vec<f32> = numbers("VIEWPOINT", vals)?;
    match v[..] {
        [tx, ty, tz, qw, qx, qy, qz] => Ok(Viewpoint {
            origin: [tx, ty, tz],
            orientation: [qw, qx, qy, qz],
        }),
        _ => Err(format!(
            "VIEWPOINT needs 7 values (tx ty tz qw qx qy qz), found {}",
            v.len()
        )),
    }
}

fn finish_header(
    mut raw: RawHeader,
    data: PcdData,
    data_offset: usize,
    data_line: usize,
    file: &str,
) -> Result<Header, IoError> {
    let at = |line| At::Line(line);
    let Some((_, names)) = raw.fields.take() else {
        return Err(IoError::malformed(
            file,
            at(data_line),
            "no FIELDS line before DATA",
        ));
    };
    let fields = field_specs(&raw, names, file)?;
    let (width, height, points) = dimensions(&raw, data_line, file)?;
    Ok(Header {
        fields,
        width,
        height,
        points,
        viewpoint: raw.viewpoint.unwrap_or_default(),
        data,
        data_offset,
        data_line,
    })
}

/// Combines FIELDS, SIZE, TYPE and COUNT (missing lines default to `4`, `F`, `1`, as
/// older PCD versions allow).
fn field_specs(raw: &RawHeader, names: Vec<String>, file: &str) -> Result<Vec<FieldSpec>, IoError> {
    let n = names.len();
    let check_len = |what: &str, line: usize, len: usize| {
        if len == n {
            Ok(())
        } else {
            Err(IoError::malformed(
                file,
                At::Line(line),
                format!("{what} has {len} entries but FIELDS has {n}"),
            ))
        }
    };
    let sizes = match &raw.sizes {
        Some((line, s)) => check_len("SIZE", *line, s.len()).map(|()| s.clone())?,
        None => vec![4; n],
    };
    let types = match &raw.types {
        Some((line, t)) => check_len("TYPE", *line, t.len()).map(|()| t.clone())?,
        None => vec!["F".to_string(); n],
    };
    let counts = match &raw.counts {
        Some((line, c)) => check_len("COUNT", *line, c.len()).map(|()| c.clone())?,
        None => vec![1; n],
    };
    let size_line = raw.sizes.as_ref().map_or(0, |s| s.0);
    let type_line = raw.types.as_ref().map_or(size_line, |t| t.0);
    let count_line = raw.counts.as_ref().map_or(0, |c| c.0);
    let mut specs = Vec::with_capacity(n);
    for (((name, size), letter), count) in names.into_iter().zip(sizes).zip(types).zip(counts) {
        let ty = ScalarType::from_pcd(&letter, size).ok_or_else(|| {
            IoError::malformed(
                file,
                At::Line(type_line),
                format!(
                    "field `{name}`: TYPE {letter} with SIZE {size} is not supported \
                     (expected F 4/8, I 1/2/4/8 or U 1/2/4/8)"
                ),
            )
        })?;
        if count == 0
            || count
                .checked_mul(size)
                .is_none_or(|w| w > u32::MAX as usize)
        {
            return Err(IoError::malformed(
                file,
                At::Line(count_line),
                format!("field `{name}`: COUNT {count}, expected from 1 to 2^32 / SIZE"),
            ));
        }
        specs.push(FieldSpec { name, ty, count });
    }
    Ok(specs)
}

/// WIDTH, HEIGHT and POINTS, filled in as PCL does when some are missing.
fn dimensions(
    raw: &RawHeader,
    data_line: usize,
    file: &str,
) -> Result<(usize, usize, usize), IoError> {
    let v = |x: Option<(usize, usize)>| x.map(|(_, v)| v);
    let (w, h, p) = (v(raw.width), v(raw.height), v(raw.points));
    let err = |line, m: String| Err(IoError::malformed(file, At::Line(line), m));
    let (width, height) = match (w, h, p) {
        (Some(w), Some(h), _) => (w, h),
        (Some(w), None, _) => (w, 1),
        (None, None, Some(p)) => (p, 1),
        (None, Some(1), Some(p)) => (p, 1),
        _ => return err(data_line, "no WIDTH (and no POINTS) before DATA".into()),
    };
    let Some(product) = width.checked_mul(height) else {
        return err(
            data_line,
            format!("WIDTH {width} × HEIGHT {height} is too large"),
        );
    };
    let points = p.unwrap_or(product);
    if points != product {
        let line = raw.points.map_or(data_line, |(l, _)| l);
        return err(
            line,
            format!("WIDTH × HEIGHT = {width} × {height} = {product} but POINTS is {points}"),
        );
    }
    Ok((width, height, points))
}

/// Bytes per point of a binary record, padding included.
fn record_size(h: &Header, file: &str) -> Result<usize, IoError> {
    h.fields
        .iter()
        .try_fold(0usize, |acc, f| acc.checked_add(f.width()))
        .ok_or_else(|| IoError::malformed(file, At::Line(h.data_line), "field sizes overflow"))
}

/// `n × row` bytes, or an error naming the header's claim when it cannot fit in `avail`.
fn needed(h: &Header, row: usize, avail: usize, what: &str, file: &str) -> Result<usize, IoError> {
    match h.points.checked_mul(row) {
        Some(need) if need <= avail => Ok(need),
        _ => Err(IoError::malformed(
            file,
            At::Byte(h.data_offset),
            format!(
                "truncated {what}: POINTS {} × {row} bytes per point needs {} bytes after \
                 the header, the file has {avail}",
                h.points,
                h.points as u128 * row as u128,
            ),
        )),
    }
}

/// Fields decoded by a binary reader: the points (when `x y z` could be decoded
/// directly) and the other fields.
type Decoded = (Option<Vec<[f32; 3]>>, Vec<RawField>);

/// Indices of the first `x`, `y` and `z` fields with COUNT 1 among `fields`.
fn coord_fields<'a>(fields: impl Iterator<Item = &'a FieldSpec>) -> Option<[usize; 3]> {
    let mut idx = [None; 3];
    for (i, f) in fields.enumerate() {
        let k = ["x", "y", "z"].iter().position(|n| *n == f.name);
        if let Some(k) = k.filter(|&k| f.count == 1 && idx[k].is_none()) {
            idx[k] = Some(i);
        }
    }
    Some([idx[0]?, idx[1]?, idx[2]?])
}

/// Splits decoded parts into points (decoded from `coords`) and the other fields.
fn split_coords(coords: Option<[usize; 3]>, parts: Vec<(&FieldSpec, CoordSrc<'_>)>) -> Decoded {
    let points = coords.map(|c| scalar::gather_points(c.map(|i| parts[i].1)));
    let fields = parts
        .iter()
        .enumerate()
        .filter(|(i, _)| !coords.is_some_and(|c| c.contains(i)))
        .map(|(_, (f, c))| raw_field(f, scalar::gather(c.ty, c.bytes, c.s)))
        .collect();
    (points, fields)
}

fn decode_binary(h: &Header, bytes: &[u8], file: &str) -> Result<Decoded, IoError> {
    let body = bytes.get(h.data_offset..).unwrap_or(&[]);
    let row = record_size(h, file)?;
    let need = needed(h, row, body.len(), "DATA binary", file)?;
    let body = &body[..need];
    let mut parts = Vec::with_capacity(h.fields.len());
    let mut offset = 0;
    for f in &h.fields {
        if !f.is_padding() {
            let s = Strided {
                stride: row,
                offset,
                count: f.count,
                n: h.points,
                endian: Endian::Little,
            };
            parts.push((
                f,
                CoordSrc {
                    bytes: body,
                    ty: f.ty,
                    s,
                },
            ));
        }
        offset += f.width();
    }
    let coords = coord_fields(parts.iter().map(|p| p.0));
    Ok(split_coords(coords, parts))
}

fn raw_field(f: &FieldSpec, data: flow_core::cloud::ColumnData) -> RawField {
    RawField {
        name: f.name.clone(),
        count: f.count,
        data,
    }
}

/// Largest ratio of LZF output to input (a 3-byte back-reference yields 264 bytes).
const LZF_MAX_RATIO: usize = 88;

fn decode_compressed(h: &Header, bytes: &[u8], file: &str) -> Result<Decoded, IoError> {
    let body = bytes.get(h.data_offset..).unwrap_or(&[]);
    let fields: Vec<&FieldSpec> = h.fields.iter().filter(|f| !f.is_padding()).collect();
    let row = fields
        .iter()
        .try_fold(0usize, |acc, f| acc.checked_add(f.width()))
        .ok_or_else(|| IoError::malformed(file, At::Line(h.data_line), "field sizes overflow"))?;
    if h.points == 0 && body.len() < 8 {
        let empty = fields
            .iter()
            .map(|f| raw_field(f, f.ty.empty_column(0)))
            .collect();
        return Ok((None, empty));
    }
    let unpacked = decompress_body(h, body, row, file)?;
    let mut parts = Vec::with_capacity(fields.len());
    let mut start = 0;
    for f in fields {
        let len = f.width() * h.points;
        let block = unpacked.get(start..start + len).unwrap_or(&[]);
        let s = Strided {
            stride: f.width(),
            offset: 0,
            count: f.count,
            n: h.points,
            endian: Endian::Little,
        };
        parts.push((
            f,
            CoordSrc {
                bytes: block,
                ty: f.ty,
                s,
            },
        ));
        start += len;
    }
    let coords = coord_fields(parts.iter().map(|p| p.0));
    Ok(split_coords(coords, parts))
}

/// Reads the two sizes and decompresses, checking each claim against the file.
fn decompress_body(h: &Header, body: &[u8], row: usize, file: &str) -> Result<Vec<u8>, IoError> {
    let at = |off: usize| At::Byte(h.data_offset + off);
    let word = |i: usize| {
        body.get(i..i + 4)
            .and_then(|b| b.try_into().ok())
            .map(u32::from_le_bytes)
    };
    let (Some(packed), Some(unpacked)) = (word(0), word(4)) else {
        return Err(IoError::malformed(
            file,
            at(0),
            format!(
                "truncated DATA binary_compressed: expected 8 bytes of sizes, found {}",
                body.len()
            ),
        ));
    };
    let (packed, unpacked) = (packed as usize, unpacked as usize);
    let avail = body.len() - 8;
    if packed > avail {
        return Err(IoError::malformed(
            file,
            at(0),
            format!("compressed size {packed} is larger than the {avail} bytes that follow"),
        ));
    }
    let expected = h.points.checked_mul(row);
    if expected != Some(unpacked) {
        return Err(IoError::malformed(
            file,
            at(4),
            format!(
                "uncompressed size {unpacked} does not match POINTS {} × {row} bytes per point",
                h.points
            ),
        ));
    }
    if unpacked > packed.saturating_mul(LZF_MAX_RATIO) {
        return Err(IoError::malformed(
            file,
            at(4),
            format!("{packed} compressed bytes cannot expand to {unpacked} bytes"),
        ));
    }
    lzf::decompress(&body[8..8 + packed], unpacked).map_err(|e| {
        IoError::malformed(
            file,
            at(8 + e.at),
            format!("corrupt compressed data: {}", e.what),
        )
    })
}

fn decode_ascii(h: &Header, bytes: &[u8], file: &str) -> Result<Vec<RawField>, IoError> {
    let text = bytes.get(h.data_offset..).unwrap_or(&[]);
    let per_point = h
        .fields
        .iter()
        .fold(0usize, |a, f| a.saturating_add(f.count));
    // Each value takes at least two bytes (a digit and a separator).
    let cap = h
        .points
        .min(text.len() / per_point.saturating_mul(2).max(1) + 1);
    let values = |count: usize| cap.saturating_mul(count).min(text.len() / 2 + 1);
    let mut cols: Vec<Option<flow_core::cloud::ColumnData>> = h
        .fields
        .iter()
        .map(|f| (!f.is_padding()).then(|| f.ty.empty_column(values(f.count))))
        .collect();
    let packed: Vec<bool> = h
        .fields
        .iter()
        .map(|f| f.ty == ScalarType::F32 && (f.name == "rgb" || f.name == "rgba"))
        .collect();
    let mut line_no = h.data_line;
    let mut points = 0;
    for line in text.split(|&b| b == b'\n') {
        line_no += 1;
        let line = line.trim_ascii();
        if line.is_empty() {
            continue;
        }
        let err = |m: String| IoError::malformed(file, At::Line(line_no), m);
        if points == h.points {
            return Err(err(format!("more data lines than POINTS {}", h.points)));
        }
        let s = std::str::from_utf8(line).map_err(|_| err("data line is not text".into()))?;
        let mut toks = s.split_ascii_whitespace();
        for (fi, f) in h.fields.iter().enumerate() {
            for _ in 0..f.count {
                let Some(tok) = toks.next() else {
                    return Err(err(format!(
                        "too few values: expected {per_point} per point"
                    )));
                };
                if let Some(col) = &mut cols[fi]
                    && !scalar::push_token(col, tok, packed[fi])
                {
                    return Err(err(format!(
                        "field `{}`: `{tok}` is not a valid {} {} value",
                        f.name,
                        f.ty.pcd_letter(),
                        f.ty.size()
                    )));
                }
            }
        }
        if toks.next().is_some() {
            return Err(err(format!(
                "too many values: expected {per_point} per point"
            )));
        }
        points += 1;
    }
    if points < h.points {
        return Err(IoError::malformed(
            file,
            At::Line(line_no),
            format!(
                "truncated DATA ascii: {points} points, POINTS says {}",
                h.points
            ),
        ));
    }
    Ok(h.fields
        .iter()
        .zip(cols)
        .filter_map(|(f, c)| c.map(|c| raw_field(f, c)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::cloud::{Column, ColumnData};

    /// Every scalar as bits; NaNs collapse to one value (text writes every NaN as `nan`).
    fn bits(d: &ColumnData) -> Vec<u64> {
        let f = |x: f64| if x.is_nan() { u64::MAX } else { x.to_bits() };
        match d {
            ColumnData::F32(v) => v.iter().map(|&x| f(x as f64)).collect(),
            ColumnData::F64(v) => v.iter().map(|&x| f(x)).collect(),
            ColumnData::I64(v) => v.iter().map(|&x| x as u64).collect(),
            ColumnData::U64(v) => v.clone(),
            d => (0..d.len()).map(|i| d.get_f64(i).map_or(0, f)).collect(),
        }
    }

    fn f32s(v: impl IntoIterator<Item = f32>) -> Vec<u64> {
        bits(&ColumnData::F32(v.into_iter().collect()))
    }

    pub(crate) fn assert_same(a: &PointCloud, b: &PointCloud) {
        assert_eq!(
            f32s(a.points.iter().flatten().copied()),
            f32s(b.points.iter().flatten().copied())
        );
        let flat =
            |v: &Option<Vec<[f32; 3]>>| v.as_ref().map(|v| f32s(v.iter().flatten().copied()));
        assert_eq!(flat(&a.normals), flat(&b.normals));
        let opt = |v: &Option<Vec<f32>>| v.as_ref().map(|v| f32s(v.iter().copied()));
        assert_eq!(opt(&a.curvature), opt(&b.curvature));
        assert_eq!(opt(&a.intensity), opt(&b.intensity));
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.labels, b.labels);
        assert_eq!((a.width, a.height), (b.width, b.height));
        assert_eq!(a.viewpoint, b.viewpoint);
        assert_eq!(a.extra.len(), b.extra.len());
        for (x, y) in a.extra.iter().zip(&b.extra) {
            assert_eq!((&x.name, x.count), (&y.name, y.count));
            assert_eq!(
                ScalarType::of(&x.data),
                ScalarType::of(&y.data),
                "{}",
                x.name
            );
            assert_eq!(bits(&x.data), bits(&y.data), "{}", x.name);
        }
    }

    /// An organized 3 × 2 cloud with NaN, every attribute and an extra column of every
    /// type, one with COUNT 3.
    pub(crate) fn full_cloud() -> PointCloud {
        let mut c = PointCloud::from_points(vec![
            [0.1, 0.2, 0.3],
            [f32::NAN, f32::NAN, f32::NAN],
            [-1.5e-7, 3.4e38, 1.0],
            [1e-45, -0.0, 2.5],
            [f32::NAN, 1.0, 2.0],
            [7.0, 8.0, 9.0],
        ]);
        c.width = 3;
        c.height = 2;
        c.viewpoint = Viewpoint {
            origin: [1.0, -2.0, 0.5],
            orientation: [0.70710677, 0.0, 0.70710677, 0.0],
        };
        c.normals = Some(vec![
            [0.0, 0.0, 1.0],
            [f32::NAN; 3],
            [1.0, 0.0, 0.0],
            [0.6, 0.8, 0.0],
            [0.0; 3],
            [0.0, 1.0, 0.0],
        ]);
        c.curvature = Some(vec![0.0, f32::NAN, 0.1, 0.2, 0.3, 1e-3]);
        c.intensity = Some(vec![0.0, 255.0, 12.5, 1.0, 2.0, 3.0]);
        c.rgb = Some(vec![
            0xff000000, 0xffffffff, 0x00ff0000, 0x7f123456, 0xffabcdef, 0,
        ]);
        c.labels = Some(vec![-1, 0, 1, i32::MAX, i32::MIN, 5]);
        let n = 6;
        let col = |name: &str, count, data| Column {
            name: name.into(),
            count,
            data,
        };
        c.extra = vec![
            col("i8", 1, ColumnData::I8(vec![-128, 127, 0, 1, -1, 5])),
            col("u8", 1, ColumnData::U8(vec![0, 255, 1, 2, 3, 4])),
            col(
                "i16",
                1,
                ColumnData::I16(vec![i16::MIN, i16::MAX, 0, 1, 2, 3]),
            ),
            col("ring", 1, ColumnData::U16(vec![0, u16::MAX, 31, 1, 2, 3])),
            col(
                "i32",
                1,
                ColumnData::I32(vec![i32::MIN, i32::MAX, 0, 1, 2, 3]),
            ),
            col("u32", 1, ColumnData::U32(vec![0, u32::MAX, 7, 1, 2, 3])),
            col(
                "t",
                1,
                ColumnData::I64(vec![i64::MIN, i64::MAX, 0, 1, 2, 3]),
            ),
            col("u64", 1, ColumnData::U64(vec![0, u64::MAX, 9, 1, 2, 3])),
            col(
                "f64",
                1,
                ColumnData::F64(vec![0.1, f64::NAN, -1e300, 5e-324, 2.0, 3.0]),
            ),
            col(
                "fpfh",
                3,
                ColumnData::F32((0..3 * n).map(|i| i as f32 * 0.37).collect()),
            ),
        ];
        c
    }

    #[test]
    fn every_encoding_round_trips_losslessly() {
        let c = full_cloud();
        for data in [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed] {
            let bytes = encode_pcd(&c, data);
            let back = parse_pcd(&bytes, "t.pcd").unwrap_or_else(|e| panic!("{data}: {e}"));
            assert_same(&c, &back);
        }
    }

    #[test]
    fn conversions_between_encodings_are_lossless() {
        let c = full_cloud();
        let mut cur = c.clone();
        for data in [
            PcdData::Ascii,
            PcdData::Binary,
            PcdData::BinaryCompressed,
            PcdData::Ascii,
            PcdData::BinaryCompressed,
            PcdData::Binary,
        ] {
            cur = parse_pcd(&encode_pcd(&cur, data), "t").unwrap();
            assert_same(&c, &cur);
        }
    }

    #[test]
    fn header_is_standard() {
        let bytes = encode_pcd(
            &PointCloud::from_points(vec![[1.0, 2.0, 3.0]]),
            PcdData::Binary,
        );
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.starts_with(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\n\
             TYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\n\
             DATA binary\n"
        ));
        assert_eq!(bytes.len(), text.find("DATA binary\n").unwrap() + 12 + 12);
    }

    #[test]
    fn ascii_writes_nan_and_rgb_as_integer() {
        let mut c = PointCloud::from_points(vec![[f32::NAN, 1.0, 0.1]]);
        c.rgb = Some(vec![0xff102030]);
        let text = String::from_utf8(encode_pcd(&c, PcdData::Ascii)).unwrap();
        assert!(
            text.contains("FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\n"),
            "{text}"
        );
        assert!(
            text.ends_with("DATA ascii\nnan 1 0.1 4279246896\n"),
            "{text}"
        );
    }

    #[test]
    fn compressed_payload_is_column_major() {
        let mut c = PointCloud::from_points(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        c.labels = Some(vec![7, 8]);
        let bytes = encode_pcd(&c, PcdData::BinaryCompressed);
        let h = parse_header(&bytes, "t").unwrap();
        let raw = decompress_body(&h, &bytes[h.data_offset..], 16, "t").unwrap();
        let mut want = Vec::new();
        for v in [1.0f32, 4.0, 2.0, 5.0, 3.0, 6.0] {
            want.extend(v.to_le_bytes());
        }
        want.extend(7i32.to_le_bytes());
        want.extend(8i32.to_le_bytes());
        assert_eq!(raw, want);
    }

    /// A file with PCL's old `_` padding (`x y z _ rgb`, SIZE 1 COUNT 4 padding).
    fn padded(data: &str, body: &[u8]) -> Vec<u8> {
        let mut b = format!(
            "# .PCD v0.7\nVERSION .7\nFIELDS x y z _ rgb\nSIZE 4 4 4 1 4\nTYPE F F F U F\n\
             COUNT 1 1 1 4 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA {data}\n"
        )
        .into_bytes();
        b.extend_from_slice(body);
        b
    }

    #[test]
    fn padding_fields_are_skipped_in_every_encoding() {
        let colour = f32::from_bits(0x00102030);
        let mut rows = Vec::new();
        let mut cols = Vec::new();
        for (p, pad) in [([1.0f32, 2.0, 3.0], 0xAAu8), ([4.0, 5.0, 6.0], 0xBB)] {
            for v in p {
                rows.extend(v.to_le_bytes());
            }
            rows.extend([pad; 4]);
            rows.extend(colour.to_le_bytes());
        }
        for k in 0..3 {
            for p in [[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]] {
                cols.extend(p[k].to_le_bytes());
            }
        }
        cols.extend(colour.to_le_bytes());
        cols.extend(colour.to_le_bytes());
        let packed = lzf::compress(&cols);
        let mut comp = (packed.len() as u32).to_le_bytes().to_vec();
        comp.extend((cols.len() as u32).to_le_bytes());
        comp.extend(packed);
        let ascii = b"1 2 3 0 0 0 0 1056816\n4 5 6 9 9 9 9 1056816\n".to_vec();
        for (data, body) in [
            ("binary", rows),
            ("binary_compressed", comp),
            ("ascii", ascii),
        ] {
            let c = parse_pcd(&padded(data, &body), "pad.pcd")
                .unwrap_or_else(|e| panic!("{data}: {e}"));
            assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "{data}");
            assert_eq!(c.rgb, Some(vec![0x00102030; 2]), "{data}");
            assert!(c.extra.is_empty(), "{data}");
        }
    }

    #[test]
    fn old_headers_default_size_type_and_layout() {
        let text = b"# .PCD v.5 - Point Cloud Data file format\nVERSION .5\nFIELDS x y z\nCOUNT 1 1 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n";
        let c = parse_pcd(text, "old.pcd").unwrap();
        assert_eq!((c.width, c.height, c.len()), (2, 1, 2));
        let text = b"VERSION .6\nCOLUMNS x y z\nSIZE 8 8 8\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0.1 0.2 0.3\n";
        let c = parse_pcd(text, "old6.pcd").unwrap();
        assert_eq!(c.points, vec![[0.1, 0.2, 0.3]]);
    }

    #[test]
    fn other_types_of_xyz_convert_and_unknown_fields_are_kept() {
        let mut b = b"FIELDS x y z strength\nSIZE 2 1 8 4\nTYPE I U F F\nCOUNT 1 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n".to_vec();
        b.extend((-3i16).to_le_bytes());
        b.push(200);
        b.extend(0.5f64.to_le_bytes());
        b.extend(9.5f32.to_le_bytes());
        let c = parse_pcd(&b, "t").unwrap();
        assert_eq!(c.points, vec![[-3.0, 200.0, 0.5]]);
        assert_eq!(c.extra[0].name, "strength");
        assert_eq!(c.extra[0].data, ColumnData::F32(vec![9.5]));
    }

    fn err(bytes: &[u8]) -> String {
        parse_pcd(bytes, "bad.pcd").unwrap_err().to_string()
    }

    #[test]
    fn errors_name_file_place_and_problem() {
        let head =
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n";
        let e = err(format!("{head}DATA binary\n").as_bytes());
        assert!(
            e.starts_with("bad.pcd: byte ") && e.contains("truncated") && e.contains("24 bytes"),
            "{e}"
        );
        let e = err(format!("{head}DATA zip\n").as_bytes());
        assert!(
            e.contains("line 8") && e.contains("unknown PCD data kind `zip`"),
            "{e}"
        );
        let e = err(b"FIELDS x y z\nSIZE 4 4\nDATA ascii\n");
        assert!(
            e.contains("line 2") && e.contains("SIZE has 2 entries but FIELDS has 3"),
            "{e}"
        );
        let e = err(b"FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nDATA ascii\n");
        assert!(
            e.contains("line 3") && e.contains("TYPE F with SIZE 2"),
            "{e}"
        );
        let e = err(b"FIELDS x y z\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n");
        assert!(
            e.contains("line 4") && e.contains("2 × 2 = 4 but POINTS is 3"),
            "{e}"
        );
        let e = err(b"FIELDS x y\nWIDTH 1\nDATA ascii\n1 2\n");
        assert!(e.contains("missing field z"), "{e}");
        let e = err(b"FIELDS x y z\nWIDTH 1\nDATA ascii\n1 2 abc\n");
        assert!(
            e.contains("line 4") && e.contains("`abc` is not a valid F 4"),
            "{e}"
        );
        let e = err(b"FIELDS x y z\nWIDTH 2\nDATA ascii\n1 2 3\n");
        assert!(
            e.contains("truncated DATA ascii: 1 points, POINTS says 2"),
            "{e}"
        );
        assert!(err(b"").contains("empty file"));
        assert!(err(b"\x89PNG\r\n\x1a\n\0\0").contains("not a PCD file"));
        let e =
            err(b"FIELDS x y z\nWIDTH 99999999999\nDATA binary_compressed\n\x10\0\0\0\0\0\0\x10");
        assert!(e.contains("compressed size 16 is larger"), "{e}");
    }

    #[test]
    fn binary_files_read_in_slices_equal_the_whole_file_read() {
        let dir = tempfile::tempdir().unwrap();
        // 100,003 points of 22 bytes: three slices, the last one short.
        let n = 100_003;
        let mut c = PointCloud::from_points(
            (0..n)
                .map(|i| [i as f32, f32::NAN, -(i as f32) * 1e-3])
                .collect(),
        );
        c.intensity = Some((0..n).map(|i| i as f32 * 0.5).collect());
        c.extra.push(Column {
            name: "ring".into(),
            count: 3,
            data: ColumnData::U16((0..3 * n).map(|i| i as u16).collect()),
        });
        let path = dir.path().join("c.pcd");
        write_pcd(&path, &c, PcdData::Binary).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() > 2 * SLICE_BYTES);
        let read = read_pcd(&path).unwrap();
        assert_same(&read, &parse_pcd(&bytes, "c.pcd").unwrap());
        assert_same(&read, &c);
        // Cut short: the same message as the whole-file reader's.
        let cut = dir.path().join("cut.pcd");
        std::fs::write(&cut, &bytes[..bytes.len() - 7]).unwrap();
        let whole = parse_pcd(&bytes[..bytes.len() - 7], &cut.display().to_string());
        assert_eq!(
            read_pcd(&cut).unwrap_err().to_string(),
            whole.unwrap_err().to_string()
        );
        // No points: the fields still exist.
        let empty = dir.path().join("empty.pcd");
        write_pcd(&empty, &c.select(&[]), PcdData::Binary).unwrap();
        let e = read_pcd(&empty).unwrap();
        assert!(e.is_empty() && e.intensity == Some(vec![]) && e.extra.len() == 1);
    }
}
