//! Plain-text point lists (`.xyz`, `.csv`, `.txt`): three or more numeric columns per
//! line, separated by spaces, tabs, commas or semicolons.
//!
//! An optional first line of names (`x y z intensity`, also `# x y z` or CloudCompare's
//! `//X Y Z`) maps columns to attributes: `x y z`, `nx ny nz` / `normal_x ...`,
//! `curvature`, `intensity` (`i`), `rgb` (packed integer), `r g b` / `red green blue`
//! (0–255), `label` (`class`). Without names the columns are `x y z`, a fourth is
//! `intensity` when there are exactly four, and further ones are extra columns `col3`,
//! `col4`, ... Other named columns become `F 8` extra columns. `#` starts a comment line.
//! The cloud read is unorganized.

use super::attrs::{self, Attr, RawField, Style};
use super::{At, IoError, atomic, buffer};
use flow_core::cloud::{ColumnData, PointCloud, Viewpoint};
use std::path::Path;

/// Reads a text point list.
pub fn read_xyz(path: &Path) -> Result<PointCloud, IoError> {
    buffer::with_file(path, |bytes| parse_xyz(bytes, &path.display().to_string()))
}

/// Parses a text point list; `name` is used in error messages.
pub fn parse_xyz(bytes: &[u8], name: &str) -> Result<PointCloud, IoError> {
    let table = Table::parse(bytes, name)?;
    let n = table.rows;
    let fields = table.into_fields();
    attrs::assemble(None, fields, n, 1, Viewpoint::default(), name, attr_of)
}

/// Writes `cloud` atomically as text with a header line of names: comma-separated for a
/// `.csv` path, space-separated otherwise.
pub fn write_xyz(path: &Path, cloud: &PointCloud) -> Result<(), IoError> {
    cloud
        .check_consistent()
        .map_err(|m| IoError::unsupported(&path.display().to_string(), m))?;
    let csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let text = encode_xyz(cloud, if csv { ',' } else { ' ' });
    atomic::write_atomic(path, text.as_bytes())
}

/// Encodes `cloud` as text: a header line of names, then one point per line.
pub fn encode_xyz(cloud: &PointCloud, sep: char) -> String {
    let fields = attrs::layout(cloud, Style::Text);
    let mut names = Vec::new();
    for f in &fields {
        if f.count == 1 {
            names.push(f.name.to_string());
        } else {
            names.extend((0..f.count).map(|j| format!("{}_{j}", f.name)));
        }
    }
    let mut out = String::with_capacity(cloud.len() * 12 * fields.len() + 64);
    out.push_str(&names.join(&sep.to_string()));
    out.push('\n');
    attrs::encode_text(&fields, cloud, sep, &mut out);
    out
}

/// The attribute of a (lower-cased, canonical) column name.
fn attr_of(name: &str) -> Option<Attr> {
    Attr::from_pcd_name(name)
}

/// Canonical PCD-style name for a header name, if it is a known alias.
fn canonical(name: &str) -> Option<&'static str> {
    Some(match name.to_ascii_lowercase().as_str() {
        "x" => "x",
        "y" => "y",
        "z" => "z",
        "nx" | "normal_x" => "normal_x",
        "ny" | "normal_y" => "normal_y",
        "nz" | "normal_z" => "normal_z",
        "curvature" => "curvature",
        "i" | "intensity" | "scalar_intensity" => "intensity",
        "rgb" | "rgba" => "rgb",
        "label" | "class" | "classification" => "label",
        "r" | "red" => "red",
        "g" | "green" => "green",
        "b" | "blue" => "blue",
        _ => return None,
    })
}

/// The numbers of a text file, column by column.
struct Table {
    names: Vec<String>,
    cols: Vec<Vec<f64>>,
    rows: usize,
}

#[derive(Clone, Copy)]
enum Sep {
    Whitespace,
    Char(char),
}

impl Sep {
    fn detect(line: &str) -> Sep {
        [',', ';']
            .into_iter()
            .find(|&c| line.contains(c))
            .map_or(Sep::Whitespace, Sep::Char)
    }

    fn split(self, line: &str) -> Vec<&str> {
        match self {
            Sep::Whitespace => line.split_ascii_whitespace().collect(),
            Sep::Char(c) => line.split(c).map(str::trim).collect(),
        }
    }
}

impl Table {
    fn parse(bytes: &[u8], file: &str) -> Result<Table, IoError> {
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Err(IoError::malformed(file, At::File, "empty file"));
        }
        let text = std::str::from_utf8(bytes)
            .map_err(|e| IoError::malformed(file, At::Byte(e.valid_up_to()), "not a text file"))?;
        let mut table = Table {
            names: Vec::new(),
            cols: Vec::new(),
            rows: 0,
        };
        let mut sep = None;
        let mut header_comment = None;
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            if let Some(rest) = line.strip_prefix("//").or_else(|| line.strip_prefix('#')) {
                if table.cols.is_empty() && table.names.is_empty() {
                    header_comment = Some(rest.trim().to_string());
                }
                continue;
            }
            let sep = *sep.get_or_insert_with(|| Sep::detect(line));
            let toks = sep.split(line);
            if table.cols.is_empty() {
                table.start(&toks, header_comment.take(), sep, text.len(), line_no, file)?;
                if !table.names.is_empty() && toks.iter().any(|t| t.parse::<f64>().is_err()) {
                    continue;
                }
            }
            table.push_row(&toks, line_no, file)?;
        }
        if table.rows == 0 {
            return Err(IoError::malformed(file, At::File, "no numeric data line"));
        }
        Ok(table)
    }

    /// Sets the column names from a header line or comment, or from defaults.
    fn start(
        &mut self,
        toks: &[&str],
        comment: Option<String>,
        sep: Sep,
        len: usize,
        line_no: usize,
        file: &str,
    ) -> Result<(), IoError> {
        let numeric = toks.iter().all(|t| t.parse::<f64>().is_ok());
        let from_comment = comment
            .map(|c| {
                sep.split(&c)
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
            })
            .filter(|n| {
                n.len() == toks.len() && n.first().is_some_and(|f| f.eq_ignore_ascii_case("x"))
            });
        let names: Vec<String> = if !numeric {
            toks.iter()
                .enumerate()
                .map(|(j, s)| column_name(s, j))
                .collect()
        } else if let Some(n) = from_comment {
            n.iter()
                .enumerate()
                .map(|(j, s)| column_name(s, j))
                .collect()
        } else {
            default_names(toks.len())
        };
        if names.len() < 3 {
            return Err(IoError::malformed(
                file,
                At::Line(line_no),
                format!("found {} columns, expected at least 3 (x y z)", names.len()),
            ));
        }
        let cap = len / (2 * names.len()) + 1;
        self.cols = names.iter().map(|_| Vec::with_capacity(cap)).collect();
        self.names = names;
        Ok(())
    }

    fn push_row(&mut self, toks: &[&str], line_no: usize, file: &str) -> Result<(), IoError> {
        let err = |m: String| IoError::malformed(file, At::Line(line_no), m);
        if toks.len() != self.cols.len() {
            return Err(err(format!(
                "found {} values, expected {} like the first line",
                toks.len(),
                self.cols.len()
            )));
        }
        for (j, tok) in toks.iter().enumerate() {
            let v = tok.parse::<f64>().map_err(|_| {
                err(format!(
                    "column {} (`{}`): `{tok}` is not a number",
                    j + 1,
                    self.names[j]
                ))
            })?;
            self.cols[j].push(v);
        }
        self.rows += 1;
        Ok(())
    }

    /// Turns the columns into fields with canonical names; `r g b` become `rgb`.
    fn into_fields(self) -> Vec<RawField> {
        let mut fields = Vec::with_capacity(self.cols.len());
        let mut colour: [Option<Vec<f64>>; 3] = Default::default();
        for (name, col) in self.names.into_iter().zip(self.cols) {
            let data = match canonical(&name) {
                Some(c @ ("red" | "green" | "blue")) => {
                    let k = ["red", "green", "blue"]
                        .iter()
                        .position(|x| *x == c)
                        .unwrap_or(0);
                    if colour[k].is_none() {
                        colour[k] = Some(col);
                        continue;
                    }
                    (name, ColumnData::F64(col))
                }
                Some("rgb") => (
                    "rgb".to_string(),
                    ColumnData::U32(col.iter().map(|&v| v as u32).collect()),
                ),
                Some(c) => (c.to_string(), ColumnData::F64(col)),
                None => (name, ColumnData::F64(col)),
            };
            fields.push(RawField {
                name: data.0,
                count: 1,
                data: data.1,
            });
        }
        if let [Some(r), Some(g), Some(b)] = colour {
            let byte = |v: f64| v.round().clamp(0.0, 255.0) as u32;
            let rgb = r
                .iter()
                .zip(&g)
                .zip(&b)
                .map(|((&r, &g), &b)| 0xff00_0000 | byte(r) << 16 | byte(g) << 8 | byte(b))
                .collect();
            fields.push(RawField {
                name: "rgb".into(),
                count: 1,
                data: ColumnData::U32(rgb),
            });
        } else {
            for (c, name) in colour.into_iter().zip(["red", "green", "blue"]) {
                if let Some(c) = c {
                    fields.push(RawField {
                        name: name.into(),
                        count: 1,
                        data: ColumnData::F64(c),
                    });
                }
            }
        }
        fields
    }
}

/// A header's column name as one token (whitespace and the separators `,` `;` → `_`,
/// empty → `colJ`), so that every format can write it back.
fn column_name(raw: &str, j: usize) -> String {
    let name: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_whitespace() || c == ',' || c == ';' {
                '_'
            } else {
                c
            }
        })
        .collect();
    if name.is_empty() {
        format!("col{j}")
    } else {
        name
    }
}

fn default_names(n: usize) -> Vec<String> {
    (0..n)
        .map(|j| match (j, n) {
            (0, _) => "x".into(),
            (1, _) => "y".into(),
            (2, _) => "z".into(),
            (3, 4) => "intensity".into(),
            _ => format!("col{j}"),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_names_become_tokens_that_write_back() {
        let c = parse_xyz(b"x,y,z,my value,\n1,2,3,4,5\n", "t.csv").unwrap();
        let names: Vec<&str> = c.extra.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["my_value", "col4"]);
        let c = parse_xyz(b"x,y,z,a;b\n1,2,3,4\n", "t.csv").unwrap();
        assert_eq!(c.extra[0].name, "a_b");
        let again = parse_xyz(encode_xyz(&c, ' ').as_bytes(), "t.xyz").unwrap();
        assert_eq!(again.len(), 1);
    }

    #[test]
    fn reads_separators_headers_and_comments() {
        let text = "# scan\nx,y,z,intensity,ring\n1,2,3,0.5,7\n4, 5, 6, 1.5, 8\n";
        let c = parse_xyz(text.as_bytes(), "a.csv").unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(c.intensity, Some(vec![0.5, 1.5]));
        assert_eq!(c.extra[0].name, "ring");
        let c = parse_xyz(b"1\t2\t3\n4\t5\t6\n", "t").unwrap();
        assert_eq!(c.len(), 2);
        let c = parse_xyz(b"1;2;3;9\n", "t").unwrap();
        assert_eq!(c.intensity, Some(vec![9.0]));
        let c = parse_xyz(b"//X Y Z R G B\n1 2 3 255 0 16\n", "t").unwrap();
        assert_eq!(c.rgb, Some(vec![0xffff0010]));
    }

    #[test]
    fn round_trip_keeps_attributes() {
        let mut c = PointCloud::from_points(vec![[0.1, -2.5, f32::NAN], [1e-30, 3e30, 7.0]]);
        c.intensity = Some(vec![0.25, 1.0]);
        c.rgb = Some(vec![0xff102030, 0x00ffffff]);
        c.labels = Some(vec![-1, 3]);
        c.normals = Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]);
        for sep in [' ', ','] {
            let text = encode_xyz(&c, sep);
            let back = parse_xyz(text.as_bytes(), "t").unwrap();
            assert_eq!(back.points[1], c.points[1]);
            assert!(back.points[0][2].is_nan());
            assert_eq!(back.intensity, c.intensity);
            assert_eq!(back.rgb, c.rgb);
            assert_eq!(back.labels, c.labels);
            assert_eq!(back.normals, c.normals);
        }
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_xyz(b"1 2 3\n4 5\n", "f.xyz").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("expected 3"), "{e}");
        let e = parse_xyz(b"1 2 3\n4 5 abc\n", "f.xyz")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a number"), "{e}");
        let e = parse_xyz(b"1 2\n", "f.xyz").unwrap_err().to_string();
        assert!(e.contains("at least 3"), "{e}");
        assert!(
            parse_xyz(b"", "f")
                .unwrap_err()
                .to_string()
                .contains("empty")
        );
    }
}
