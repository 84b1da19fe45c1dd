//! `io.write`: writes a cloud port to files, for inspecting intermediate stages.

use std::path::PathBuf;

use flow_core::prelude::*;

use super::{PcdData, WriteOptions, write_cloud};

/// File format of `io.write`.
#[derive(Clone, Copy, Debug, Default, Deserialize, JsonSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FileFormat {
    /// PCD.
    #[default]
    Pcd,
    /// PLY.
    Ply,
    /// Space-separated text columns.
    Xyz,
}

/// PCD encoding of `io.write`.
#[derive(Clone, Copy, Debug, Default, Deserialize, JsonSchema, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Encoding {
    /// Text.
    Ascii,
    /// Raw little-endian rows.
    #[default]
    Binary,
    /// LZF-compressed columns (PCL's layout).
    BinaryCompressed,
}

/// Parameters of `io.write`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WriteParams {
    /// Output folder, relative to the working folder (with `--out`, files go to `OUT/<node id>/`).
    #[serde(default = "default_dir")]
    pub dir: PathBuf,
    /// File format.
    #[serde(default)]
    pub format: FileFormat,
    /// PCD encoding; PLY is written binary unless `ascii`.
    #[serde(default)]
    pub data: Encoding,
}

fn default_dir() -> PathBuf {
    PathBuf::from("out/clouds")
}

impl Params for WriteParams {}

/// The `io.write` plugin.
pub struct Write;

impl Plugin for Write {
    type Params = WriteParams;
    fn name(&self) -> &'static str {
        "io.write"
    }
    fn doc(&self) -> &'static str {
        "writes each frame's cloud to DIR/<sequence>/NAME.pcd|ply|xyz and passes it on"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to write")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the same cloud")]
    }
    fn build(&self, p: WriteParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let dir = match ctx.out_dir {
            Some(out) => out.join(ctx.node_id),
            None => p.dir.clone(),
        };
        Ok(BuiltNode::Stateless(Box::new(WriteNode { dir, p })))
    }
}

struct WriteNode {
    dir: PathBuf,
    p: WriteParams,
}

impl Node for WriteNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        let ext = match self.p.format {
            FileFormat::Pcd => "pcd",
            FileFormat::Ply => "ply",
            FileFormat::Xyz => "xyz",
        };
        let folder = self.dir.join(ctx.sequence);
        std::fs::create_dir_all(&folder)
            .map_err(|e| format!("cannot create {}: {e}", folder.display()))?;
        let path = folder.join(format!("{}.{ext}", ctx.name));
        let options = WriteOptions {
            pcd: match self.p.data {
                Encoding::Ascii => PcdData::Ascii,
                Encoding::Binary => PcdData::Binary,
                Encoding::BinaryCompressed => PcdData::BinaryCompressed,
            },
            ply_ascii: self.p.data == Encoding::Ascii,
        };
        write_cloud(&path, cloud, options)?;
        Ok(Outputs::new().with("cloud", cloud.clone()))
    }
}
