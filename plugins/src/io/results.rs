//! `io.results`: per-frame `NAME.objects.json` and `NAME.labeled.pcd`, and `summary.json`
//! (layout in `shared/design/formats.md`), each written atomically.

use std::path::PathBuf;

use flow_core::fsutil::write_atomic;
use flow_core::prelude::*;
use serde_json::{Value as Json, json};

use super::{PcdData, pcd};

/// Parameters of `io.results`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ResultsParams {
    /// Output folder, relative to the working folder; `flow run --out DIR` takes precedence.
    #[serde(default = "default_dir")]
    pub dir: PathBuf,
    /// Also write every object's descriptors into `objects.json`.
    #[serde(default)]
    pub descriptors: bool,
    /// Also write `NAME.labeled.pcd` (the clustered points with `cluster` and `label`).
    #[serde(default = "yes")]
    pub labeled: bool,
    /// Write each frame's node timings (`timings_ms`) into `objects.json`; off, the files
    /// of a frame are byte-identical from run to run.
    #[serde(default = "yes")]
    pub timings: bool,
}

fn default_dir() -> PathBuf {
    PathBuf::from("out")
}
fn yes() -> bool {
    true
}

impl Params for ResultsParams {}

/// The `io.results` plugin.
pub struct Results;

impl Plugin for Results {
    type Params = ResultsParams;
    fn name(&self) -> &'static str {
        "io.results"
    }
    fn doc(&self) -> &'static str {
        "writes NAME.objects.json, NAME.labeled.pcd and summary.json per formats.md, atomically (nothing in flow train)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "the frame's objects",
        )]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "the same objects",
        )]
    }
    fn build(&self, p: ResultsParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let from_cli = ctx.out_dir.is_some();
        let dir = ctx.out_dir.map_or_else(|| p.dir.clone(), PathBuf::from);
        if ctx.mode == Mode::Run {
            remove_stale_temps(&dir);
        }
        Ok(BuiltNode::Stateless(Box::new(ResultsNode {
            dir,
            p,
            from_cli,
            training: ctx.mode == Mode::Train,
        })))
    }
}

struct ResultsNode {
    dir: PathBuf,
    p: ResultsParams,
    /// `--out` given: the runtime writes `summary.json` itself.
    from_cli: bool,
    /// `flow train`: results of training frames are not written.
    training: bool,
}

/// Removes the temp files a killed run left (`.NAME.PID.tmp`, see `write_atomic`) in
/// `dir` and its sequence folders, so only complete files remain.
fn remove_stale_temps(dir: &std::path::Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            remove_stale_temps(&path);
        } else if name.starts_with('.') && name.ends_with(".tmp") {
            let _ = std::fs::remove_file(&path);
        }
    }
}

/// `objects.json` of one frame.
pub fn objects_json(
    frame: &str,
    classes: &[String],
    objects: &Objects,
    timings: &[(String, f64)],
    descriptors: bool,
) -> Json {
    let items: Vec<Json> = objects
        .items
        .iter()
        .enumerate()
        .map(|(id, o)| {
            let mut j = json!({"id": id, "points": o.indices.len(), "centroid": o.centroid});
            if let Some(l) = &o.label {
                j["label"] = classes.get(l.class).map_or(json!(l.class), |c| json!(c));
                j["score"] = json!(l.score);
            }
            if let Some(t) = o.track {
                j["track"] = json!(t);
            }
            if let Some(b) = &o.obb {
                j["obb"] = json!({"center": b.center, "extent": b.extent, "rotation": b.rotation});
            }
            if descriptors && !o.descriptors.is_empty() {
                let d: serde_json::Map<String, Json> = o
                    .descriptors
                    .iter()
                    .map(|(k, v)| (k.clone(), if v.len() == 1 { json!(v[0]) } else { json!(v) }))
                    .collect();
                j["descriptors"] = Json::Object(d);
            }
            j
        })
        .collect();
    let timings: serde_json::Map<String, Json> =
        timings.iter().map(|(k, v)| (k.clone(), json!(v))).collect();
    json!({"frame": frame, "classes": classes, "objects": items, "timings_ms": timings})
}

/// The clustered points with `cluster` (object id, -1 for none) and `label` (class, -1) columns.
pub fn labeled_cloud(objects: &Objects) -> PointCloud {
    let src = &objects.cloud;
    let cluster = objects.point_ids();
    let mut label = vec![-1i32; src.len()];
    for o in &objects.items {
        if let Some(l) = &o.label {
            for &i in &o.indices {
                if let Some(slot) = label.get_mut(i) {
                    *slot = l.class as i32;
                }
            }
        }
    }
    let mut c = PointCloud::from_points(src.points.clone());
    c.width = src.width;
    c.height = src.height;
    c.viewpoint = src.viewpoint;
    c.extra = vec![
        Column {
            name: "cluster".into(),
            count: 1,
            data: ColumnData::I32(cluster),
        },
        Column {
            name: "label".into(),
            count: 1,
            data: ColumnData::I32(label),
        },
    ];
    c
}

impl Node for ResultsNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        if self.training {
            return Ok(Outputs::new().with("objects", objects.clone()));
        }
        let dir = self.dir.join(ctx.sequence);
        let timings: &[(String, f64)] = if self.p.timings { ctx.timings_ms } else { &[] };
        let mut j = objects_json(ctx.name, ctx.classes, objects, timings, self.p.descriptors);
        if !self.p.timings
            && let Some(m) = j.as_object_mut()
        {
            m.remove("timings_ms");
        }
        let path = dir.join(format!("{}.objects.json", ctx.name));
        let text = serde_json::to_string_pretty(&j)?;
        write_atomic(&path, text.as_bytes())
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        if self.p.labeled {
            let path = dir.join(format!("{}.labeled.pcd", ctx.name));
            pcd::write_pcd(&path, &labeled_cloud(objects), PcdData::Binary)?;
        }
        Ok(Outputs::new().with("objects", objects.clone()))
    }

    fn result_exists(&self, info: &FrameInfo) -> Option<bool> {
        let dir = self.dir.join(&info.sequence);
        let json = dir.join(format!("{}.objects.json", info.name));
        let pcd = dir.join(format!("{}.labeled.pcd", info.name));
        Some(json.is_file() && (!self.p.labeled || pcd.is_file()))
    }

    fn after_run(&self, summary: &Json) -> NodeResult<()> {
        if self.from_cli || self.training {
            return Ok(());
        }
        let path = self.dir.join("summary.json");
        let text = serde_json::to_string_pretty(summary)?;
        write_atomic(&path, text.as_bytes())
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn objects() -> Objects {
        let cloud = PointCloud::from_points(vec![
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [5.0, 5.0, 5.0],
            [0.5, 0.0, 1.0],
        ]);
        let mut a = Object::from_indices(&cloud, vec![0, 1, 3]);
        a.label = Some(Label {
            class: 1,
            score: 0.75,
        });
        a.track = Some(4);
        a.descriptors.insert("vfh".into(), vec![vec![1.0, 2.0]]);
        Objects {
            cloud: Arc::new(cloud),
            items: vec![a],
        }
    }

    #[test]
    fn objects_json_has_the_documented_shape() {
        let classes = ["tee".to_string(), "elbow".to_string()];
        let j = objects_json(
            "scene_0000",
            &classes,
            &objects(),
            &[("crop".into(), 1.5)],
            true,
        );
        assert_eq!(j["frame"], "scene_0000");
        assert_eq!(j["objects"][0]["label"], "elbow");
        assert_eq!(j["objects"][0]["score"], 0.75);
        assert_eq!(j["objects"][0]["track"], 4);
        assert_eq!(j["objects"][0]["points"], 3);
        assert_eq!(j["objects"][0]["centroid"], json!([0.5, 0.0, 1.0]));
        assert_eq!(j["objects"][0]["descriptors"]["vfh"], json!([1.0, 2.0]));
        assert_eq!(j["timings_ms"]["crop"], 1.5);
        let plain = objects_json("f", &classes, &objects(), &[], false);
        assert!(plain["objects"][0].get("descriptors").is_none());
        assert!(plain["objects"][0].get("obb").is_none());
    }

    #[test]
    fn labeled_cloud_marks_cluster_and_class_and_reads_back() {
        let c = labeled_cloud(&objects());
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.labeled.pcd");
        pcd::write_pcd(&p, &c, PcdData::Binary).unwrap();
        let text = std::fs::read(&p).unwrap();
        let header = String::from_utf8_lossy(&text[..text.len().min(300)]).into_owned();
        assert!(header.contains("FIELDS x y z cluster label"), "{header}");
        let back = super::super::read_cloud(&p).unwrap();
        assert_eq!(back.len(), 4);
        let all: Vec<i32> = back
            .extra
            .iter()
            .find(|c| c.name == "cluster")
            .map(|c| (0..4).map(|i| c.data.get_f64(i).unwrap() as i32).collect())
            .unwrap();
        assert_eq!(all, vec![0, 0, -1, 0]);
        let labels = back.labels.clone().or_else(|| {
            back.extra
                .iter()
                .find(|c| c.name == "label")
                .map(|c| (0..4).map(|i| c.data.get_f64(i).unwrap() as i32).collect())
        });
        assert_eq!(labels, Some(vec![1, 1, -1, 1]));
    }
}
