//! flow-core: the engine of `flow`. It knows no algorithm: it defines what travels on
//! edges ([`value`], [`cloud`], [`objects`], [`truth`]), the plugin contract
//! ([`plugin`], [`params`], [`registry`]), graph files and their checker ([`spec`],
//! [`check`], [`diag`]), and the runtime that drives frames through a graph
//! ([`runtime`]).

pub mod check;
pub mod cloud;
pub mod diag;
pub mod fsutil;
pub mod learn;
pub mod objects;
pub mod params;
pub mod plugin;
pub mod registry;
pub mod runtime;
pub mod seed;
pub mod share;
pub mod spec;
pub mod svalue;
pub mod testkit;
pub mod truth;
pub mod value;

/// The names a plugin crate needs, in one import.
pub mod prelude {
    pub use crate::cloud::{Column, ColumnData, PointCloud, Viewpoint};
    pub use crate::objects::{Label, Object, Objects};
    pub use crate::plugin::{
        BuildContext, BuiltNode, FinishContext, FrameContext, FrameInfo, FrameSource, Inputs, Mode,
        Node, NodeError, NodeResult, Outputs, ParamIssue, Params, Plugin, PortSpec, Source,
        SourceFrame, StatefulNode,
    };
    pub use crate::registry::Registry;
    pub use crate::truth::{Obb, Truth, TruthObject};
    pub use crate::value::{Metrics, PortType, Value};
    pub use schemars::JsonSchema;
    pub use serde::Deserialize;
}
