//! Mapping between a file's fields and [`PointCloud`] attributes, both ways, shared by
//! every format.

use super::scalar::{self, Endian, ScalarType, Strided};
use super::{At, IoError};
use flow_core::cloud::{Column, ColumnData, PointCloud, Viewpoint};

/// One decoded field of a file: `n × count` scalars, point-major.
#[derive(Debug)]
pub(crate) struct RawField {
    pub name: String,
    pub count: usize,
    pub data: ColumnData,
}

/// The named attributes a field can map to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Attr {
    X,
    Y,
    Z,
    Nx,
    Ny,
    Nz,
    Curvature,
    Intensity,
    Rgb,
    Label,
}

impl Attr {
    /// The attribute of a PCD field name (also our text header names).
    pub fn from_pcd_name(name: &str) -> Option<Attr> {
        Some(match name {
            "x" => Attr::X,
            "y" => Attr::Y,
            "z" => Attr::Z,
            "normal_x" => Attr::Nx,
            "normal_y" => Attr::Ny,
            "normal_z" => Attr::Nz,
            "curvature" => Attr::Curvature,
            "intensity" => Attr::Intensity,
            "rgb" | "rgba" => Attr::Rgb,
            "label" => Attr::Label,
            _ => return None,
        })
    }
}

type Slot = Option<(String, ColumnData)>;

/// Builds a cloud from decoded fields. Every field must hold `width × height × count`
/// scalars. Fields that `attr_of` maps (with COUNT 1) become attributes, the others
/// extra columns; `x`, `y` and `z` are required unless `points` were decoded already
/// (then further `x`/`y`/`z` fields are extra columns).
pub(crate) fn assemble(
    points: Option<Vec<[f32; 3]>>,
    fields: Vec<RawField>,
    width: usize,
    height: usize,
    viewpoint: Viewpoint,
    file: &str,
    attr_of: impl Fn(&str) -> Option<Attr>,
) -> Result<PointCloud, IoError> {
    let names: Vec<String> = fields.iter().map(|f| f.name.clone()).collect();
    let mut slots: [Slot; 10] = Default::default();
    let mut extra = Vec::new();
    for f in fields {
        let slot = attr_of(&f.name)
            .filter(|&a| f.count == 1 && slots[a as usize].is_none())
            .filter(|&a| points.is_none() || !matches!(a, Attr::X | Attr::Y | Attr::Z))
            .filter(|&a| a != Attr::Rgb || ScalarType::of(&f.data).size() == 4);
        match slot {
            Some(a) => slots[a as usize] = Some((f.name, f.data)),
            None => extra.push(Column {
                name: f.name,
                count: f.count,
                data: f.data,
            }),
        }
    }
    let [x, y, z, nx, ny, nz, curv, inten, rgb, label] = slots;
    let points = match (points, x, y, z) {
        (Some(p), ..) => p,
        (None, Some(x), Some(y), Some(z)) => zip3(x.1, y.1, z.1),
        _ => return Err(missing_xyz(file, &names)),
    };
    let normals = match (nx, ny, nz) {
        (Some(a), Some(b), Some(c)) => Some(zip3(a.1, b.1, c.1)),
        (a, b, c) => {
            extra.extend([a, b, c].into_iter().flatten().map(|(name, data)| Column {
                name,
                count: 1,
                data,
            }));
            None
        }
    };
    let cloud = PointCloud {
        points,
        normals,
        curvature: curv.map(|c| scalar::to_f32(c.1)),
        intensity: inten.map(|c| scalar::to_f32(c.1)),
        rgb: rgb.and_then(|c| scalar::to_bits32(c.1)),
        labels: label.map(|c| scalar::to_i32(c.1)),
        width,
        height,
        viewpoint,
        extra,
    };
    cloud
        .check_consistent()
        .map_err(|m| IoError::malformed(file, At::File, m))?;
    Ok(cloud)
}

fn missing_xyz(file: &str, names: &[String]) -> IoError {
    let missing: Vec<&str> = ["x", "y", "z"]
        .into_iter()
        .filter(|m| !names.iter().any(|n| n == m))
        .collect();
    let what = if missing.is_empty() {
        "fields x, y and z must each have COUNT 1".to_string()
    } else {
        format!("missing field {}", missing.join(", "))
    };
    IoError::malformed(
        file,
        At::File,
        format!(
            "{what}: a point cloud needs x, y and z, the file has [{}]",
            names.join(" ")
        ),
    )
}

fn zip3(a: ColumnData, b: ColumnData, c: ColumnData) -> Vec<[f32; 3]> {
    let (a, b, c) = (scalar::to_f32(a), scalar::to_f32(b), scalar::to_f32(c));
    a.iter()
        .zip(&b)
        .zip(&c)
        .map(|((&a, &b), &c)| [a, b, c])
        .collect()
}

/// Where the values of an output field come from.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Src<'a> {
    Coord(usize),
    Normal(usize),
    Curvature,
    Intensity,
    /// The packed colour, as `u32` bits or as an `f32` holding them.
    Rgb,
    /// One byte of the packed colour (`shift` 16 = red, 8 = green, 0 = blue, 24 = alpha).
    RgbByte(u32),
    Label,
    Extra(&'a ColumnData),
}

/// One field as a writer lays it out.
#[derive(Clone, Debug)]
pub(crate) struct OutField<'a> {
    pub name: &'a str,
    pub ty: ScalarType,
    pub count: usize,
    pub src: Src<'a>,
}

/// How a format names and types the attributes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Style {
    /// PCD binary: `rgb` as `F 4` (PCL's `PointXYZRGB`).
    PcdBinary,
    /// PCD ASCII and text: `rgb` as `U 4`, so that opaque colours (NaN bit patterns as
    /// floats) survive as text.
    Text,
    /// PLY: `nx ny nz`, colour as `red green blue [alpha]` bytes.
    Ply,
}

/// The fields a writer emits for `cloud`; attributes whose length differs from the
/// point count are left out.
pub(crate) fn layout(cloud: &PointCloud, style: Style) -> Vec<OutField<'_>> {
    let n = cloud.points.len();
    let f = |name, src| OutField {
        name,
        ty: ScalarType::F32,
        count: 1,
        src,
    };
    let mut out = vec![
        f("x", Src::Coord(0)),
        f("y", Src::Coord(1)),
        f("z", Src::Coord(2)),
    ];
    if cloud.normals.as_ref().is_some_and(|v| v.len() == n) {
        let names = match style {
            Style::Ply => ["nx", "ny", "nz"],
            _ => ["normal_x", "normal_y", "normal_z"],
        };
        out.extend((0..3).map(|k| f(names[k], Src::Normal(k))));
    }
    if cloud.curvature.as_ref().is_some_and(|v| v.len() == n) {
        out.push(f("curvature", Src::Curvature));
    }
    if cloud.intensity.as_ref().is_some_and(|v| v.len() == n) {
        out.push(f("intensity", Src::Intensity));
    }
    if let Some(rgb) = cloud.rgb.as_ref().filter(|v| v.len() == n) {
        push_colour(&mut out, rgb, style);
    }
    if cloud.labels.as_ref().is_some_and(|v| v.len() == n) {
        out.push(OutField {
            ty: ScalarType::I32,
            ..f("label", Src::Label)
        });
    }
    for c in &cloud.extra {
        if c.count > 0 && c.data.len() == n * c.count {
            out.push(OutField {
                name: &c.name,
                ty: ScalarType::of(&c.data),
                count: c.count,
                src: Src::Extra(&c.data),
            });
        }
    }
    out
}

fn push_colour(out: &mut Vec<OutField<'_>>, rgb: &[u32], style: Style) {
    let field = |name, ty, src| OutField {
        name,
        ty,
        count: 1,
        src,
    };
    match style {
        Style::PcdBinary => out.push(field("rgb", ScalarType::F32, Src::Rgb)),
        Style::Text => out.push(field("rgb", ScalarType::U32, Src::Rgb)),
        Style::Ply => {
            for (name, shift) in [("red", 16), ("green", 8), ("blue", 0)] {
                out.push(field(name, ScalarType::U8, Src::RgbByte(shift)));
            }
            if rgb.iter().any(|c| c >> 24 != 0xff) {
                out.push(field("alpha", ScalarType::U8, Src::RgbByte(24)));
            }
        }
    }
}

/// Encodes field `f` of every point into `buf` at the places `s` describes.
pub(crate) fn scatter_field(buf: &mut [u8], s: Strided, f: &OutField<'_>, cloud: &PointCloud) {
    use scalar::scatter;
    fn opt(v: &Option<Vec<f32>>) -> impl Iterator<Item = f32> + '_ {
        v.iter().flatten().copied()
    }
    let normals = cloud.normals.as_deref().unwrap_or(&[]);
    let rgb = cloud.rgb.as_deref().unwrap_or(&[]);
    match f.src {
        Src::Coord(k) => scatter(buf, s, cloud.points.iter().map(|p| p[k])),
        Src::Normal(k) => scatter(buf, s, normals.iter().map(|p| p[k])),
        Src::Curvature => scatter(buf, s, opt(&cloud.curvature)),
        Src::Intensity => scatter(buf, s, opt(&cloud.intensity)),
        Src::Rgb if f.ty == ScalarType::F32 => {
            scatter(buf, s, rgb.iter().map(|&c| f32::from_bits(c)))
        }
        Src::Rgb => scatter(buf, s, rgb.iter().copied()),
        Src::RgbByte(shift) => scatter(buf, s, rgb.iter().map(|&c| (c >> shift) as u8)),
        Src::Label => scatter(buf, s, cloud.labels.iter().flatten().copied()),
        Src::Extra(d) => scalar::scatter_column(buf, s, d),
    }
}

/// Writes scalar `j` of point `i` of field `f` as text.
pub(crate) fn fmt_field(
    out: &mut String,
    f: &OutField<'_>,
    cloud: &PointCloud,
    i: usize,
    j: usize,
) {
    use std::fmt::Write as _;
    let get = |v: &Option<Vec<f32>>| v.as_ref().and_then(|v| v.get(i).copied());
    let colour = cloud
        .rgb
        .as_ref()
        .and_then(|v| v.get(i).copied())
        .unwrap_or(0);
    match f.src {
        Src::Coord(k) => scalar::fmt_f32(out, cloud.points[i][k]),
        Src::Normal(k) => {
            let n = cloud.normals.as_ref().and_then(|v| v.get(i));
            scalar::fmt_f32(out, n.map_or(f32::NAN, |n| n[k]));
        }
        Src::Curvature => scalar::fmt_f32(out, get(&cloud.curvature).unwrap_or(f32::NAN)),
        Src::Intensity => scalar::fmt_f32(out, get(&cloud.intensity).unwrap_or(f32::NAN)),
        Src::Rgb => {
            let _ = write!(out, "{colour}");
        }
        Src::RgbByte(shift) => {
            let _ = write!(out, "{}", (colour >> shift) as u8);
        }
        Src::Label => {
            let l = cloud.labels.as_ref().and_then(|v| v.get(i).copied());
            let _ = write!(out, "{}", l.unwrap_or(-1));
        }
        Src::Extra(d) => scalar::fmt_scalar(out, d, i * f.count + j),
    }
}

/// Encodes every field row-major (one record of all fields per point), little endian.
pub(crate) fn encode_rows(fields: &[OutField<'_>], cloud: &PointCloud, out: &mut Vec<u8>) {
    let stride: usize = fields.iter().map(|f| f.ty.size() * f.count).sum();
    let n = cloud.points.len();
    let start = out.len();
    out.resize(start + n * stride, 0);
    let body = &mut out[start..];
    let mut offset = 0;
    for f in fields {
        let s = Strided {
            stride,
            offset,
            count: f.count,
            n,
            endian: Endian::Little,
        };
        scatter_field(body, s, f, cloud);
        offset += f.ty.size() * f.count;
    }
}

/// Encodes every point as one text line, values separated by `sep`.
pub(crate) fn encode_text(
    fields: &[OutField<'_>],
    cloud: &PointCloud,
    sep: char,
    out: &mut String,
) {
    for i in 0..cloud.points.len() {
        let mut first = true;
        for f in fields {
            for j in 0..f.count {
                if !first {
                    out.push(sep);
                }
                first = false;
                fmt_field(out, f, cloud, i, j);
            }
        }
        out.push('\n');
    }
}
