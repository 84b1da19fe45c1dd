//! `io.read`: frames from a file or a folder of files, with their ground truth.

use std::path::{Path, PathBuf};

use flow_core::prelude::*;

use super::read_cloud;

/// Parameters of `io.read`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReadParams {
    /// A cloud file, or a folder of frames read recursively in name order
    /// (each sub-folder is a sequence); relative to the graph file's folder.
    pub path: PathBuf,
    /// Only files whose name matches this pattern (`*` any run of characters, `?` one).
    #[serde(default)]
    pub glob: Option<String>,
    /// Folder with the ground truth files (`NAME.gt.pcd`, `NAME.gt.json`), mirroring the
    /// input's sub-folders; by default they are looked for next to each frame.
    #[serde(default)]
    pub truth_dir: Option<PathBuf>,
}

impl Params for ReadParams {}

/// The `io.read` source.
pub struct Read;

impl Source for Read {
    type Params = ReadParams;
    fn name(&self) -> &'static str {
        "io.read"
    }
    fn doc(&self) -> &'static str {
        "reads PCD, PLY or XYZ frames from a file or a folder (sub-folders are sequences), with ground truth"
    }
    fn open(&self, p: ReadParams, ctx: &BuildContext) -> Result<Box<dyn FrameSource>, String> {
        let root = resolve(ctx.graph_dir, &p.path);
        let truth_dir = p.truth_dir.as_ref().map(|t| resolve(ctx.graph_dir, t));
        let frames = list_frames(&root, p.glob.as_deref())?;
        if frames.is_empty() {
            return Err(format!("no point-cloud files in {}", root.display()));
        }
        Ok(Box::new(Reader {
            frames,
            root,
            truth_dir,
        }))
    }
}

/// A path from a graph file: relative paths resolve against the graph file's folder.
fn resolve(base: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        base.join(path)
    }
}

/// True for files that hold ground truth rather than a frame.
fn is_truth(name: &str) -> bool {
    name.ends_with(".gt.pcd") || name.ends_with(".gt.json")
}

fn is_cloud(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    [".pcd", ".ply", ".xyz", ".csv", ".txt"]
        .iter()
        .any(|e| lower.ends_with(e))
        && !is_truth(name)
}

/// Matches `*` and `?` wildcards against a whole file name.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    let (mut i, mut j, mut star, mut mark) = (0, 0, None, 0);
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// Every frame file under `root` in name order, recursively; one file if `root` is a file.
pub fn list_frames(root: &Path, glob: Option<&str>) -> Result<Vec<FrameInfo>, String> {
    let meta =
        std::fs::metadata(root).map_err(|e| format!("cannot read {}: {e}", root.display()))?;
    if meta.is_file() {
        return Ok(vec![info(root, String::new())]);
    }
    let mut out = Vec::new();
    walk(root, root, glob, &mut out)?;
    Ok(out)
}

fn info(path: &Path, sequence: String) -> FrameInfo {
    let file = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match file.rfind('.') {
        Some(dot) if dot > 0 => file[..dot].to_string(),
        _ => file,
    };
    FrameInfo {
        name,
        sequence,
        path: Some(path.to_path_buf()),
    }
}

fn walk(
    root: &Path,
    dir: &Path,
    glob: Option<&str>,
    out: &mut Vec<FrameInfo>,
) -> Result<(), String> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("cannot list {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for path in entries {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.starts_with('.') {
            continue;
        }
        if path.is_dir() {
            walk(root, &path, glob, out)?;
        } else if is_cloud(&name) && glob.is_none_or(|g| glob_match(g, &name)) {
            let seq = dir
                .strip_prefix(root)
                .map(|p| p.to_string_lossy().into_owned())
                .unwrap_or_default();
            out.push(info(&path, seq));
        }
    }
    Ok(())
}

struct Reader {
    frames: Vec<FrameInfo>,
    root: PathBuf,
    truth_dir: Option<PathBuf>,
}

impl Reader {
    /// The folder where the truth of `frame` is: `truth_dir/<sequence>`, or next to the frame.
    fn truth_folder(&self, frame: &FrameInfo, path: &Path) -> PathBuf {
        match &self.truth_dir {
            Some(t) if self.root.is_dir() => t.join(&frame.sequence),
            Some(t) => t.clone(),
            None => path.parent().map(Path::to_path_buf).unwrap_or_default(),
        }
    }
}

impl FrameSource for Reader {
    fn frames(&self) -> &[FrameInfo] {
        &self.frames
    }

    fn load(&self, index: usize, _seed: u64) -> Result<SourceFrame, String> {
        let frame = &self.frames[index];
        let path = frame.path.as_deref().ok_or("frame has no file")?;
        let cloud = read_cloud(path).map_err(|e| e.to_string())?;
        let dir = self.truth_folder(frame, path);
        let truth = load_truth(&dir, &frame.name, cloud.len())?;
        Ok(SourceFrame { cloud, truth })
    }
}

/// Reads `NAME.gt.pcd` (per point `instance`, `class`) and `NAME.gt.json` (objects) from `dir`.
pub fn load_truth(dir: &Path, name: &str, points: usize) -> Result<Option<Truth>, String> {
    let pcd = dir.join(format!("{name}.gt.pcd"));
    let json = dir.join(format!("{name}.gt.json"));
    if !pcd.exists() && !json.exists() {
        return Ok(None);
    }
    let mut truth = Truth::default();
    if pcd.exists() {
        let gt = read_cloud(&pcd).map_err(|e| e.to_string())?;
        if gt.len() != points {
            return Err(format!(
                "{} has {} points but its frame has {points}: the truth must hold the same points in the same order",
                pcd.display(),
                gt.len()
            ));
        }
        let column = |field: &str| -> Result<Vec<i32>, String> {
            let c = gt
                .extra
                .iter()
                .find(|c| c.name == field && c.count == 1)
                .ok_or_else(|| format!("{} has no field `{field}`", pcd.display()))?;
            Ok((0..gt.len())
                .map(|i| c.data.get_f64(i).map_or(-1, |v| v as i32))
                .collect())
        };
        truth.instance = Some(column("instance")?);
        truth.class = Some(column("class")?);
    }
    if json.exists() {
        #[derive(serde::Deserialize)]
        struct File {
            #[serde(default)]
            objects: Vec<TruthObject>,
        }
        let text = std::fs::read_to_string(&json)
            .map_err(|e| format!("cannot read {}: {e}", json.display()))?;
        let f: File =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", json.display()))?;
        truth.objects = f.objects;
    }
    Ok(Some(truth))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glob_matches_wildcards() {
        assert!(glob_match("*.pcd", "scene_0001.pcd"));
        assert!(glob_match("scene_000?.pcd", "scene_0001.pcd"));
        assert!(!glob_match("*.ply", "scene_0001.pcd"));
        assert!(glob_match("*", ""));
        assert!(glob_match("a*b*c", "aXXbYYc"));
        assert!(!glob_match("a*b*c", "aXXbYY"));
    }

    #[test]
    fn folders_are_read_recursively_in_name_order_without_truth_files() {
        let d = tempfile::tempdir().unwrap();
        for f in [
            "b/2.pcd",
            "b/1.pcd",
            "a/9.xyz",
            "a/9.gt.pcd",
            "a/9.gt.json",
            "a/notes.md",
            "top.ply",
        ] {
            let p = d.path().join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, "").unwrap();
        }
        let frames = list_frames(d.path(), None).unwrap();
        let got: Vec<(String, String)> = frames
            .iter()
            .map(|f| (f.sequence.clone(), f.name.clone()))
            .collect();
        let want = [("a", "9"), ("b", "1"), ("b", "2"), ("", "top")];
        assert_eq!(got, want.map(|(s, n)| (s.to_string(), n.to_string())));
        assert_eq!(list_frames(d.path(), Some("*.pcd")).unwrap().len(), 2);
    }
}
