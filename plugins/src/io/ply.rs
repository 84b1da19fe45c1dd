//! PLY point clouds: reader for `ascii`, `binary_little_endian` and
//! `binary_big_endian`, writer for binary little endian (default) and ASCII.
//!
//! The `vertex` element's scalar properties map to attributes: `x y z`, `nx ny nz`
//! (or `normal_x ...`), `curvature`, `intensity` (`scalar_intensity`), `red green blue
//! [alpha]` (bytes, or floats in 0..1), `label` (`class`, `scalar_label`); all others
//! become typed extra columns. Other elements (faces, ...) are skipped. PCL's
//! `obj_info num_cols / num_rows` lines restore an organized layout.

use super::attrs::{self, Attr, OutField, RawField, Style};
use super::scalar::{self, Endian, ScalarType, Strided};
use super::{At, IoError, atomic, buffer};
use flow_core::cloud::{ColumnData, PointCloud, Viewpoint};
use std::path::Path;

/// Reads a PLY file.
pub fn read_ply(path: &Path) -> Result<PointCloud, IoError> {
    buffer::with_file(path, |bytes| parse_ply(bytes, &path.display().to_string()))
}

/// Parses PLY bytes; `name` is used in error messages.
pub fn parse_ply(bytes: &[u8], name: &str) -> Result<PointCloud, IoError> {
    if bytes.is_empty() {
        return Err(IoError::malformed(name, At::File, "empty file"));
    }
    let h = parse_header(bytes, name)?;
    let fields = match h.format {
        Format::Ascii => decode_ascii(&h, bytes, name)?,
        Format::Binary(e) => decode_binary(&h, bytes, e, name)?,
    };
    let fields = merge_colour(fields);
    let n = h.vertex().map_or(0, |v| v.count);
    let (w, ht) = match h.layout {
        Some((w, ht)) if w.checked_mul(ht) == Some(n) => (w, ht),
        _ => (n, 1),
    };
    attrs::assemble(
        None,
        fields,
        w,
        ht,
        Viewpoint::default(),
        name,
        Attr::from_pcd_name,
    )
}

/// Writes `cloud` atomically as PLY, binary little endian unless `ascii`.
pub fn write_ply(path: &Path, cloud: &PointCloud, ascii: bool) -> Result<(), IoError> {
    cloud
        .check_consistent()
        .map_err(|m| IoError::unsupported(&path.display().to_string(), m))?;
    atomic::write_atomic(path, &encode_ply(cloud, ascii))
}

/// Encodes `cloud` as PLY (binary little endian unless `ascii`). Extra columns with
/// COUNT > 1 become properties `name_0`, `name_1`, ...
pub fn encode_ply(cloud: &PointCloud, ascii: bool) -> Vec<u8> {
    let fields = attrs::layout(cloud, Style::Ply);
    let mut head = String::from("ply\n");
    head.push_str(if ascii {
        "format ascii 1.0\n"
    } else {
        "format binary_little_endian 1.0\n"
    });
    head.push_str("comment written by flow\n");
    if cloud.is_organized() && cloud.width * cloud.height == cloud.len() {
        head.push_str(&format!(
            "obj_info num_cols {}\nobj_info num_rows {}\n",
            cloud.width, cloud.height
        ));
    }
    head.push_str(&format!("element vertex {}\n", cloud.len()));
    for f in &fields {
        push_properties(&mut head, f);
    }
    head.push_str("end_header\n");
    let mut out = head.into_bytes();
    if ascii {
        let mut text = String::with_capacity(cloud.len() * fields.len() * 10);
        attrs::encode_text(&fields, cloud, ' ', &mut text);
        out.extend_from_slice(text.as_bytes());
    } else {
        attrs::encode_rows(&fields, cloud, &mut out);
    }
    out
}

fn push_properties(head: &mut String, f: &OutField<'_>) {
    let ty = f.ty.ply_name();
    if f.count == 1 {
        head.push_str(&format!("property {ty} {}\n", f.name));
    } else {
        for j in 0..f.count {
            head.push_str(&format!("property {ty} {}_{j}\n", f.name));
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    Binary(Endian),
}

#[derive(Clone, Debug)]
enum Prop {
    Scalar(ScalarType),
    List(ScalarType, ScalarType),
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<(String, Prop)>,
    line: usize,
}

#[derive(Debug)]
struct Header {
    format: Format,
    elements: Vec<Element>,
    layout: Option<(usize, usize)>,
    data_offset: usize,
    data_line: usize,
}

impl Header {
    fn vertex(&self) -> Option<&Element> {
        self.elements.iter().find(|e| e.name == "vertex")
    }
}

fn parse_header(bytes: &[u8], file: &str) -> Result<Header, IoError> {
    let mut lines = HeaderLines {
        bytes,
        pos: 0,
        no: 0,
    };
    let first = lines.next_line(file)?;
    if first.map(str::trim) != Some("ply") {
        return Err(IoError::malformed(
            file,
            At::Line(1),
            "not a PLY file: no `ply` magic line",
        ));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut cols_rows = (None, None);
    while let Some(line) = lines.next_line(file)? {
        let err = |m: String| IoError::malformed(file, At::Line(lines.no), m);
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        match toks.as_slice() {
            [] | ["comment", ..] => {}
            ["obj_info", "num_cols", v] => cols_rows.0 = v.parse().ok(),
            ["obj_info", "num_rows", v] => cols_rows.1 = v.parse().ok(),
            ["obj_info", ..] => {}
            ["format", kind, _version] => format = Some(parse_format(kind).map_err(err)?),
            ["element", name, count] => {
                let count = count
                    .parse()
                    .map_err(|_| err(format!("element {name}: `{count}` is not a count")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                    line: lines.no,
                });
            }
            ["property", ..] => {
                let prop = parse_property(&toks).map_err(err)?;
                elements
                    .last_mut()
                    .ok_or_else(|| err("property before any element".into()))?
                    .props
                    .push(prop);
            }
            ["end_header"] => {
                let format =
                    format.ok_or_else(|| err("no format line before end_header".into()))?;
                if !elements.iter().any(|e| e.name == "vertex") {
                    return Err(err("no vertex element".into()));
                }
                let layout = match cols_rows {
                    (Some(w), Some(h)) => Some((w, h)),
                    _ => None,
                };
                return Ok(Header {
                    format,
                    elements,
                    layout,
                    data_offset: lines.pos,
                    data_line: lines.no,
                });
            }
            _ => return Err(err(format!("unexpected header line `{}`", line.trim()))),
        }
    }
    Err(IoError::malformed(
        file,
        At::Line(lines.no),
        "truncated header: no end_header line",
    ))
}

struct HeaderLines<'a> {
    bytes: &'a [u8],
    pos: usize,
    no: usize,
}

impl<'a> HeaderLines<'a> {
    fn next_line(&mut self, file: &str) -> Result<Option<&'a str>, IoError> {
        if self.pos >= self.bytes.len() {
            return Ok(None);
        }
        let rest = &self.bytes[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        self.no += 1;
        self.pos = (self.pos + end + 1).min(self.bytes.len());
        std::str::from_utf8(&rest[..end])
            .map(Some)
            .map_err(|_| IoError::malformed(file, At::Line(self.no), "header line is not text"))
    }
}

fn parse_format(kind: &str) -> Result<Format, String> {
    match kind {
        "ascii" => Ok(Format::Ascii),
        "binary_little_endian" => Ok(Format::Binary(Endian::Little)),
        "binary_big_endian" => Ok(Format::Binary(Endian::Big)),
        _ => Err(format!(
            "unknown format `{kind}`: expected ascii, binary_little_endian or binary_big_endian"
        )),
    }
}

fn ply_type(name: &str) -> Result<ScalarType, String> {
    ScalarType::from_ply(name).ok_or_else(|| format!("unknown property type `{name}`"))
}

fn parse_property(toks: &[&str]) -> Result<(String, Prop), String> {
    match toks {
        ["property", "list", count, item, name] => Ok((
            name.to_string(),
            Prop::List(ply_type(count)?, ply_type(item)?),
        )),
        ["property", ty, name] => Ok((name.to_string(), Prop::Scalar(ply_type(ty)?))),
        _ => Err(format!("malformed property line `{}`", toks.join(" "))),
    }
}

/// A scalar property: its name and type.
type Property<'h> = (&'h str, ScalarType);

/// The scalar properties of the vertex element (lists are not supported there).
fn vertex_props<'h>(
    h: &'h Header,
    file: &str,
) -> Result<(&'h Element, Vec<Property<'h>>), IoError> {
    let Some(v) = h.vertex() else {
        return Err(IoError::malformed(file, At::File, "no vertex element"));
    };
    let mut props = Vec::with_capacity(v.props.len());
    for (name, p) in &v.props {
        match p {
            Prop::Scalar(t) => props.push((name.as_str(), *t)),
            Prop::List(..) => {
                return Err(IoError::malformed(
                    file,
                    At::Line(v.line),
                    format!("vertex list property `{name}` is not supported"),
                ));
            }
        }
    }
    Ok((v, props))
}

fn decode_binary(
    h: &Header,
    bytes: &[u8],
    endian: Endian,
    file: &str,
) -> Result<Vec<RawField>, IoError> {
    let (v, props) = vertex_props(h, file)?;
    let mut pos = h.data_offset;
    for e in h.elements.iter().take_while(|e| e.name != "vertex") {
        pos = skip_binary(e, bytes, pos, endian, file)?;
    }
    let stride: usize = props.iter().map(|p| p.1.size()).sum();
    let body = bytes.get(pos..).unwrap_or(&[]);
    let need = v
        .count
        .checked_mul(stride)
        .filter(|&n| n <= body.len())
        .ok_or_else(|| {
            IoError::malformed(
                file,
                At::Byte(pos),
                format!(
                    "truncated: element vertex {} × {stride} bytes needs {} bytes, the file has {}",
                    v.count,
                    v.count as u128 * stride as u128,
                    body.len()
                ),
            )
        })?;
    let body = &body[..need];
    let mut offset = 0;
    let mut out = Vec::with_capacity(props.len());
    for (name, ty) in props {
        let s = Strided {
            stride,
            offset,
            count: 1,
            n: v.count,
            endian,
        };
        out.push(RawField {
            name: name.to_string(),
            count: 1,
            data: scalar::gather(ty, body, s),
        });
        offset += ty.size();
    }
    Ok(out)
}

/// Skips the instances of a non-vertex element in binary data, returning the new offset.
fn skip_binary(
    e: &Element,
    bytes: &[u8],
    mut pos: usize,
    endian: Endian,
    file: &str,
) -> Result<usize, IoError> {
    let truncated = |pos| {
        IoError::malformed(
            file,
            At::Byte(pos),
            format!("truncated in element {}", e.name),
        )
    };
    if e.props.is_empty() {
        return Ok(pos);
    }
    for _ in 0..e.count {
        for (_, p) in &e.props {
            match p {
                Prop::Scalar(t) => pos = pos.saturating_add(t.size()),
                Prop::List(ct, it) => {
                    let raw = bytes
                        .get(pos..pos + ct.size())
                        .ok_or_else(|| truncated(pos))?;
                    let col = scalar::gather(
                        *ct,
                        raw,
                        Strided {
                            stride: ct.size(),
                            offset: 0,
                            count: 1,
                            n: 1,
                            endian,
                        },
                    );
                    let len = col.get_f64(0).unwrap_or(0.0).max(0.0) as usize;
                    pos =
                        pos.saturating_add(len.saturating_mul(it.size()).saturating_add(ct.size()));
                }
            }
            if pos > bytes.len() {
                return Err(truncated(bytes.len()));
            }
        }
    }
    Ok(pos)
}

fn decode_ascii(h: &Header, bytes: &[u8], file: &str) -> Result<Vec<RawField>, IoError> {
    let (v, props) = vertex_props(h, file)?;
    let text = bytes.get(h.data_offset..).unwrap_or(&[]);
    let mut lines = text
        .split(|&b| b == b'\n')
        .enumerate()
        .map(|(i, l)| (h.data_line + 1 + i, l.trim_ascii()))
        .filter(|(_, l)| !l.is_empty());
    let before = h
        .elements
        .iter()
        .take_while(|e| e.name != "vertex")
        .fold(0usize, |acc, e| acc.saturating_add(e.count));
    for _ in 0..before {
        if lines.next().is_none() {
            return Err(IoError::malformed(
                file,
                At::File,
                "truncated before the vertex data",
            ));
        }
    }
    let cap = v.count.min(text.len() / (2 * props.len()).max(1) + 1);
    let mut cols: Vec<ColumnData> = props.iter().map(|p| p.1.empty_column(cap)).collect();
    for k in 0..v.count {
        let Some((no, line)) = lines.next() else {
            return Err(IoError::malformed(
                file,
                At::File,
                format!("truncated: {k} vertices, element vertex says {}", v.count),
            ));
        };
        ascii_vertex(line, &props, &mut cols)
            .map_err(|m| IoError::malformed(file, At::Line(no), m))?;
    }
    Ok(props
        .iter()
        .zip(cols)
        .map(|((name, _), data)| RawField {
            name: name.to_string(),
            count: 1,
            data,
        })
        .collect())
}

fn ascii_vertex(
    line: &[u8],
    props: &[(&str, ScalarType)],
    cols: &mut [ColumnData],
) -> Result<(), String> {
    let s = std::str::from_utf8(line).map_err(|_| "vertex line is not text".to_string())?;
    let toks: Vec<&str> = s.split_ascii_whitespace().collect();
    if toks.len() != props.len() {
        return Err(format!(
            "found {} values, expected {}",
            toks.len(),
            props.len()
        ));
    }
    for ((tok, (name, ty)), col) in toks.iter().zip(props).zip(cols.iter_mut()) {
        if !scalar::push_token(col, tok, false) {
            return Err(format!(
                "property `{name}`: `{tok}` is not a valid {}",
                ty.ply_name()
            ));
        }
    }
    Ok(())
}

/// Renames PLY's attribute names to PCD's and packs `red green blue [alpha]` into `rgb`.
fn merge_colour(fields: Vec<RawField>) -> Vec<RawField> {
    let mut out = Vec::with_capacity(fields.len());
    let mut chan: [Option<RawField>; 4] = Default::default();
    for mut f in fields {
        let k = match f.name.as_str() {
            "red" | "r" | "diffuse_red" => Some(0),
            "green" | "g" | "diffuse_green" => Some(1),
            "blue" | "b" | "diffuse_blue" => Some(2),
            "alpha" | "a" => Some(3),
            _ => None,
        };
        if let Some(k) = k.filter(|&k| chan[k].is_none()) {
            chan[k] = Some(f);
            continue;
        }
        if let Some(c) = canonical(&f.name) {
            f.name = c.to_string();
        }
        out.push(f);
    }
    let [r, g, b, a] = chan;
    match (r, g, b) {
        (Some(r), Some(g), Some(b)) => out.push(RawField {
            name: "rgb".into(),
            count: 1,
            data: ColumnData::U32(pack(&r.data, &g.data, &b.data, a.as_ref().map(|a| &a.data))),
        }),
        (r, g, b) => out.extend([r, g, b, a].into_iter().flatten()),
    }
    out
}

fn canonical(name: &str) -> Option<&'static str> {
    Some(match name {
        "nx" => "normal_x",
        "ny" => "normal_y",
        "nz" => "normal_z",
        "scalar_intensity" => "intensity",
        "class" | "scalar_label" => "label",
        _ => return None,
    })
}

/// One colour channel value as a byte (floats are taken as 0..1).
fn channel(d: &ColumnData, i: usize) -> u32 {
    let v = d.get_f64(i).unwrap_or(0.0);
    let v = if ScalarType::of(d).is_float() {
        v * 255.0
    } else {
        v
    };
    v.round().clamp(0.0, 255.0) as u32
}

fn pack(r: &ColumnData, g: &ColumnData, b: &ColumnData, a: Option<&ColumnData>) -> Vec<u32> {
    (0..r.len())
        .map(|i| {
            let alpha = a.map_or(255, |a| channel(a, i));
            alpha << 24 | channel(r, i) << 16 | channel(g, i) << 8 | channel(b, i)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::cloud::Column;

    fn sample() -> PointCloud {
        let mut c = PointCloud::from_points(vec![
            [0.5, -1.0, 2.0],
            [f32::NAN, 3.0, 1e-20],
            [1.0, 2.0, 3.0],
            [4.0, 5.0, 6.0],
        ]);
        c.width = 2;
        c.height = 2;
        c.normals = Some(vec![[0.0, 0.0, 1.0]; 4]);
        c.intensity = Some(vec![1.0, 2.0, 3.0, 4.0]);
        c.rgb = Some(vec![0xff010203, 0x80ffffff, 0, 0xffabcdef]);
        c.labels = Some(vec![-1, 0, 1, 2]);
        c.extra.push(Column {
            name: "ring".into(),
            count: 1,
            data: ColumnData::U16(vec![1, 2, 3, 4]),
        });
        c
    }

    fn same(a: &PointCloud, b: &PointCloud) {
        let bits = |c: &PointCloud| {
            c.points
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(a), bits(b));
        assert_eq!((a.width, a.height), (b.width, b.height));
        assert_eq!(a.normals, b.normals);
        assert_eq!(a.intensity, b.intensity);
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.labels, b.labels);
        assert_eq!(a.extra, b.extra);
    }

    #[test]
    fn binary_and_ascii_round_trip() {
        let c = sample();
        for ascii in [false, true] {
            let bytes = encode_ply(&c, ascii);
            let back = parse_ply(&bytes, "t.ply").unwrap();
            same(&c, &back);
        }
    }

    #[test]
    fn reads_big_endian_and_skips_faces() {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n".to_vec();
        b.extend([3u8]);
        for i in [0i32, 1, 2] {
            b.extend(i.to_be_bytes());
        }
        for v in [1.5f64, -2.0, 3.25] {
            b.extend(v.to_be_bytes());
        }
        b.extend([10u8, 20, 30]);
        let c = parse_ply(&b, "be.ply").unwrap();
        assert_eq!(c.points, vec![[1.5, -2.0, 3.25]]);
        assert_eq!(c.rgb, Some(vec![0xff0a141e]));
    }

    #[test]
    fn ascii_with_faces_first_and_errors() {
        let t = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3\n4 5 6\n3 0 1 1\n";
        let c = parse_ply(t, "a.ply").unwrap();
        assert_eq!(c.len(), 2);
        let e = parse_ply(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n", "a.ply").unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
        let e = parse_ply(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n", "a.ply").unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
    }
}
