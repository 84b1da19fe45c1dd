//! What travels on an edge, and the port types that the checker matches.

use std::any::Any;
use std::collections::BTreeMap;
use std::fmt;
use std::sync::Arc;

use crate::cloud::PointCloud;
use crate::objects::Objects;

/// Named numbers and tables a node reports (per frame or at the end of a run).
pub type Metrics = BTreeMap<String, serde_json::Value>;

/// The type of a port; an edge joins an output and an input of the same type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PortType {
    /// A point cloud.
    Cloud,
    /// The segmented objects of a frame.
    Objects,
    /// Named metrics.
    Metrics,
    /// A plugin-defined type, matched by name.
    Custom(&'static str),
}

impl fmt::Display for PortType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PortType::Cloud => f.write_str("Cloud"),
            PortType::Objects => f.write_str("Objects"),
            PortType::Metrics => f.write_str("Metrics"),
            PortType::Custom(name) => f.write_str(name),
        }
    }
}

/// A value on an edge; cheap to clone (shared behind `Arc`, copied only when changed).
#[derive(Clone)]
pub enum Value {
    /// A point cloud.
    Cloud(Arc<PointCloud>),
    /// The segmented objects of a frame.
    Objects(Arc<Objects>),
    /// Named metrics.
    Metrics(Arc<Metrics>),
    /// A plugin-defined value; the name must equal the port's `Custom` name.
    Custom(&'static str, Arc<dyn Any + Send + Sync>),
}

impl Value {
    /// The port type this value fits.
    pub fn port_type(&self) -> PortType {
        match self {
            Value::Cloud(_) => PortType::Cloud,
            Value::Objects(_) => PortType::Objects,
            Value::Metrics(_) => PortType::Metrics,
            Value::Custom(name, _) => PortType::Custom(name),
        }
    }
}

impl fmt::Debug for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Cloud(c) => write!(f, "Cloud({} points)", c.len()),
            Value::Objects(o) => write!(f, "Objects({} objects)", o.items.len()),
            Value::Metrics(m) => write!(f, "Metrics({m:?})"),
            Value::Custom(name, _) => write!(f, "Custom({name})"),
        }
    }
}

impl From<PointCloud> for Value {
    fn from(c: PointCloud) -> Self {
        Value::Cloud(Arc::new(c))
    }
}

impl From<Arc<PointCloud>> for Value {
    fn from(c: Arc<PointCloud>) -> Self {
        Value::Cloud(c)
    }
}

impl From<Objects> for Value {
    fn from(o: Objects) -> Self {
        Value::Objects(Arc::new(o))
    }
}

impl From<Arc<Objects>> for Value {
    fn from(o: Arc<Objects>) -> Self {
        Value::Objects(o)
    }
}

impl From<Metrics> for Value {
    fn from(m: Metrics) -> Self {
        Value::Metrics(Arc::new(m))
    }
}
