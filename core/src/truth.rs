//! Ground truth that rides with a frame: per point and per object.

use serde::{Deserialize, Serialize};

/// An oriented box: centre, full side lengths and rotation (columns are the box axes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    /// Centre in the sensor frame, metres.
    pub center: [f64; 3],
    /// Full side lengths along the box axes, metres.
    pub extent: [f64; 3],
    /// Row-major rotation; its columns are the box axes in the sensor frame.
    pub rotation: [[f64; 3]; 3],
}

/// One true object of a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthObject {
    /// Instance id; equals the per-point `instance` value.
    pub id: i64,
    /// Class name.
    pub label: String,
    /// The object's whole model box at its true pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obb: Option<Obb>,
    /// Track id, stable across the frames of a sequence.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track: Option<i64>,
}

/// Ground truth of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Truth {
    /// Per point of the input cloud: instance id, `-1` for background.
    pub instance: Option<Vec<i32>>,
    /// Per point of the input cloud: class index, `-1` for background.
    pub class: Option<Vec<i32>>,
    /// The true objects.
    pub objects: Vec<TruthObject>,
}
