//! `flow info` and `flow convert`: the file tools a user reaches for first.

use std::path::{Path, PathBuf};

use flow_core::cloud::{ColumnData, PointCloud};
use flow_plugins::io::{self, Format, PcdData, WriteOptions};
use serde_json::{Value as Json, json};

/// PCD encodings on the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DataArg {
    /// Text.
    Ascii,
    /// Raw little-endian rows.
    Binary,
    /// LZF-compressed columns (PCL's layout).
    #[value(name = "binary_compressed")]
    BinaryCompressed,
}

impl From<DataArg> for PcdData {
    fn from(d: DataArg) -> PcdData {
        match d {
            DataArg::Ascii => PcdData::Ascii,
            DataArg::Binary => PcdData::Binary,
            DataArg::BinaryCompressed => PcdData::BinaryCompressed,
        }
    }
}

fn type_name(d: &ColumnData) -> &'static str {
    match d {
        ColumnData::I8(_) => "I1",
        ColumnData::U8(_) => "U1",
        ColumnData::I16(_) => "I2",
        ColumnData::U16(_) => "U2",
        ColumnData::I32(_) => "I4",
        ColumnData::U32(_) => "U4",
        ColumnData::I64(_) => "I8",
        ColumnData::U64(_) => "U8",
        ColumnData::F32(_) => "F4",
        ColumnData::F64(_) => "F8",
    }
}

/// The fields of a cloud as `(name, type, count)`, named attributes first.
fn fields(c: &PointCloud) -> Vec<(String, String, usize)> {
    let mut f: Vec<(String, String, usize)> = ["x", "y", "z"]
        .iter()
        .map(|n| (n.to_string(), "F4".into(), 1))
        .collect();
    if c.normals.is_some() {
        f.extend(
            ["normal_x", "normal_y", "normal_z"]
                .iter()
                .map(|n| (n.to_string(), "F4".into(), 1)),
        );
    }
    if c.curvature.is_some() {
        f.push(("curvature".into(), "F4".into(), 1));
    }
    if c.intensity.is_some() {
        f.push(("intensity".into(), "F4".into(), 1));
    }
    if c.rgb.is_some() {
        f.push(("rgba".into(), "U4".into(), 1));
    }
    if c.labels.is_some() {
        f.push(("label".into(), "I4".into(), 1));
    }
    f.extend(
        c.extra
            .iter()
            .map(|col| (col.name.clone(), type_name(&col.data).into(), col.count)),
    );
    f
}

/// The `DATA` line of a PCD header, if the bytes hold one.
fn pcd_data(bytes: &[u8]) -> Option<String> {
    let head = &bytes[..bytes.len().min(4096)];
    String::from_utf8_lossy(head)
        .lines()
        .find_map(|l| l.strip_prefix("DATA ").map(|d| d.trim().to_string()))
}

/// What `flow info` says of one file.
pub fn info(path: &Path) -> Result<Json, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let cloud = io::parse_cloud(&bytes, &path.display().to_string()).map_err(|e| e.to_string())?;
    let format = match io::sniff(&bytes) {
        Format::Pcd => format!("PCD ({})", pcd_data(&bytes).unwrap_or_else(|| "?".into())),
        Format::Ply => {
            let head = String::from_utf8_lossy(&bytes[..bytes.len().min(512)]).into_owned();
            let enc = head
                .lines()
                .find_map(|l| l.strip_prefix("format "))
                .unwrap_or("?")
                .to_string();
            format!("PLY ({enc})")
        }
        Format::Xyz => "text columns".to_string(),
    };
    let bounds = cloud.bounds().map(|(lo, hi)| json!({"min": lo, "max": hi}));
    let vp = cloud.viewpoint;
    Ok(json!({
        "file": path.display().to_string(),
        "format": format,
        "fields": fields(&cloud).iter().map(|(n, t, c)| json!({"name": n, "type": t, "count": c})).collect::<Vec<_>>(),
        "points": cloud.len(),
        "valid_points": cloud.valid_count(),
        "width": cloud.width,
        "height": cloud.height,
        "organized": cloud.is_organized(),
        "bounds": bounds,
        "viewpoint": {"origin": vp.origin, "orientation": vp.orientation},
    }))
}

/// Prints `flow info` for each file; returns the exit status.
pub fn cmd_info(files: &[PathBuf], as_json: bool) -> i32 {
    let mut status = 0;
    let mut all = Vec::new();
    for f in files {
        match info(f) {
            Ok(j) => all.push(j),
            Err(e) => {
                eprintln!("error: {e}");
                status = 2;
            }
        }
    }
    if as_json {
        println!("{}", serde_json::to_string_pretty(&all).unwrap_or_default());
        return status;
    }
    for j in &all {
        println!("{}", j["file"].as_str().unwrap_or(""));
        println!("  format      {}", j["format"].as_str().unwrap_or(""));
        let f: Vec<String> = j["fields"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|f| {
                let count = f["count"].as_u64().unwrap_or(1);
                let c = if count > 1 {
                    format!("×{count}")
                } else {
                    String::new()
                };
                format!(
                    "{}:{}{c}",
                    f["name"].as_str().unwrap_or(""),
                    f["type"].as_str().unwrap_or("")
                )
            })
            .collect();
        println!("  fields      {}", f.join(" "));
        println!(
            "  points      {} ({} valid)",
            j["points"], j["valid_points"]
        );
        println!(
            "  layout      {} × {}{}",
            j["width"],
            j["height"],
            if j["organized"] == true {
                " (organized)"
            } else {
                ""
            }
        );
        match j["bounds"].as_object() {
            Some(b) => println!("  bounds      min {} max {}", b["min"], b["max"]),
            None => println!("  bounds      (no valid point)"),
        }
        println!(
            "  viewpoint   {} {}",
            j["viewpoint"]["origin"], j["viewpoint"]["orientation"]
        );
    }
    status
}

/// `flow convert IN OUT`: any readable format to the one of OUT's extension.
pub fn cmd_convert(input: &Path, output: &Path, data: Option<DataArg>, ascii: bool) -> i32 {
    let cloud = match io::read_cloud(input) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return 2;
        }
    };
    let options = WriteOptions {
        pcd: data.map_or(PcdData::Binary, PcdData::from),
        ply_ascii: ascii || matches!(data, Some(DataArg::Ascii)),
    };
    match io::write_cloud(output, &cloud, options) {
        Ok(()) => {
            eprintln!("flow: wrote {} points to {}", cloud.len(), output.display());
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}
