//! Point-cloud file formats: PCD ([`pcd`]), PLY ([`ply`]) and text columns ([`xyz`]).
//!
//! [`read_cloud`] detects the format from the file's content, never its extension;
//! [`write_cloud`] picks it from the extension. Readers never panic and never allocate
//! more than a small multiple of the file's size, whatever its header claims; every
//! error names the file, the line or byte offset, and what was expected.

mod atomic;
mod attrs;
mod buffer;
mod error;
mod lzf;
pub mod pcd;
pub mod ply;
pub mod read;
pub mod results;
mod scalar;
pub mod write;
pub mod xyz;

pub use error::{At, IoError};
pub use pcd::PcdData;

use flow_core::cloud::PointCloud;
use std::path::Path;

/// The formats [`read_cloud`] recognises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// PCL's PCD.
    Pcd,
    /// Stanford PLY.
    Ply,
    /// Text columns (`.xyz`, `.csv`, `.txt`).
    Xyz,
}

/// Options of [`write_cloud`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    /// Encoding of `.pcd` output (binary by default).
    pub pcd: PcdData,
    /// Write `.ply` output as ASCII instead of binary little endian.
    pub ply_ascii: bool,
}

/// Detects the format of file content: a PCD header (`# .PCD`, or a first keyword
/// `VERSION`/`FIELDS`/`COLUMNS`), the `ply` magic line, else text columns.
pub fn sniff(bytes: &[u8]) -> Format {
    if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
        return Format::Ply;
    }
    for line in bytes.split(|&b| b == b'\n').take(64) {
        let line = line.trim_ascii();
        if line.is_empty() {
            continue;
        }
        if line.starts_with(b"# .PCD") {
            return Format::Pcd;
        }
        if line.starts_with(b"#") {
            continue;
        }
        let key = line
            .split(|b| b.is_ascii_whitespace())
            .next()
            .unwrap_or(b"");
        return match key {
            b"VERSION" | b"FIELDS" | b"COLUMNS" => Format::Pcd,
            _ => Format::Xyz,
        };
    }
    Format::Xyz
}

/// Reads a point cloud from a PCD, PLY or text file, detecting the format from its
/// content. A PCD file goes to [`pcd::read_pcd`], which reads binary data in slices;
/// the others are read whole.
pub fn read_cloud(path: &Path) -> Result<PointCloud, IoError> {
    if sniff_file(path)? == Some(Format::Pcd) {
        return pcd::read_pcd(path);
    }
    buffer::with_file(path, |bytes| {
        parse_cloud(bytes, &path.display().to_string())
    })
}

/// [`sniff`] on the file's first 64 KiB, `None` when they are not enough to tell.
fn sniff_file(path: &Path) -> Result<Option<Format>, IoError> {
    use std::io::Read as _;
    const HEAD: u64 = pcd::HEAD_BYTES;
    let mut head = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(HEAD).read_to_end(&mut head))
        .map_err(|e| IoError::os(path, e))?;
    if head.is_empty() {
        return Ok(None);
    }
    // A line cut at the end of the head could read as another keyword: leave it out.
    if head.len() as u64 == HEAD {
        let whole_lines = head.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        head.truncate(whole_lines);
        if head.is_empty() {
            return Ok(None);
        }
    }
    Ok(Some(sniff(&head)))
}

/// Parses a point cloud of any supported format; `name` is used in error messages.
pub fn parse_cloud(bytes: &[u8], name: &str) -> Result<PointCloud, IoError> {
    if bytes.is_empty() {
        return Err(IoError::malformed(name, At::File, "empty file"));
    }
    match sniff(bytes) {
        Format::Pcd => pcd::parse_pcd(bytes, name),
        Format::Ply => ply::parse_ply(bytes, name),
        // Neither a header nor text columns: the reader the extension names says more
        // (`garbage.pcd`: "not a PCD file" rather than "not a text file").
        Format::Xyz => xyz::parse_xyz(bytes, name).or_else(|e| {
            let ext = Path::new(name).extension().and_then(|e| e.to_str());
            match ext.map(str::to_ascii_lowercase).as_deref() {
                Some("pcd") => pcd::parse_pcd(bytes, name),
                Some("ply") => ply::parse_ply(bytes, name),
                _ => Err(e),
            }
        }),
    }
}

/// Writes `cloud` atomically in the format of the path's extension: `.pcd`, `.ply`,
/// or `.xyz`/`.txt` (space-separated) / `.csv` (comma-separated).
pub fn write_cloud(path: &Path, cloud: &PointCloud, options: WriteOptions) -> Result<(), IoError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "pcd" => pcd::write_pcd(path, cloud, options.pcd),
        "ply" => ply::write_ply(path, cloud, options.ply_ascii),
        "xyz" | "txt" | "csv" => xyz::write_xyz(path, cloud),
        _ => Err(IoError::unsupported(
            &path.display().to_string(),
            format!("unknown output extension `.{ext}`: expected .pcd, .ply, .xyz, .csv or .txt"),
        )),
    }
}

/// Registers the io family: `io.read` (source), `io.results`, `io.write`.
pub fn register(r: &mut flow_core::registry::Registry) {
    r.add_source(read::Read);
    r.add(results::Results);
    r.add(write::Write);
}
