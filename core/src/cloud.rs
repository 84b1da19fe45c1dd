//! `PointCloud`: positions plus optional per-point attributes, organized or not.
//!
//! Positions are `f32` metres in the sensor frame. Invalid returns of an organized
//! cloud are kept as `NaN` so that `index = row * width + column` holds. Fields a
//! reader does not map to a named attribute are carried as typed [`Column`]s, so a
//! file read and written back keeps them.

use serde::{Deserialize, Serialize};

/// The sensor pose stored with a cloud (PCD's `VIEWPOINT tx ty tz qw qx qy qz`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Viewpoint {
    /// Sensor origin, metres.
    pub origin: [f32; 3],
    /// Sensor orientation as a unit quaternion `[w, x, y, z]`.
    pub orientation: [f32; 4],
}

impl Default for Viewpoint {
    fn default() -> Self {
        Viewpoint {
            origin: [0.0; 3],
            orientation: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

/// The values of one extra field, one variant per scalar type PCD can store.
#[derive(Clone, Debug, PartialEq)]
pub enum ColumnData {
    /// `I 1`
    I8(Vec<i8>),
    /// `U 1`
    U8(Vec<u8>),
    /// `I 2`
    I16(Vec<i16>),
    /// `U 2`
    U16(Vec<u16>),
    /// `I 4`
    I32(Vec<i32>),
    /// `U 4`
    U32(Vec<u32>),
    /// `I 8`
    I64(Vec<i64>),
    /// `U 8`
    U64(Vec<u64>),
    /// `F 4`
    F32(Vec<f32>),
    /// `F 8`
    F64(Vec<f64>),
}

impl ColumnData {
    /// Number of scalars stored (points × count).
    pub fn len(&self) -> usize {
        match self {
            ColumnData::I8(v) => v.len(),
            ColumnData::U8(v) => v.len(),
            ColumnData::I16(v) => v.len(),
            ColumnData::U16(v) => v.len(),
            ColumnData::I32(v) => v.len(),
            ColumnData::U32(v) => v.len(),
            ColumnData::I64(v) => v.len(),
            ColumnData::U64(v) => v.len(),
            ColumnData::F32(v) => v.len(),
            ColumnData::F64(v) => v.len(),
        }
    }

    /// True when no scalar is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The scalar at `i` as `f64` (exact for every type but 64-bit integers above 2^53).
    pub fn get_f64(&self, i: usize) -> Option<f64> {
        Some(match self {
            ColumnData::I8(v) => *v.get(i)? as f64,
            ColumnData::U8(v) => *v.get(i)? as f64,
            ColumnData::I16(v) => *v.get(i)? as f64,
            ColumnData::U16(v) => *v.get(i)? as f64,
            ColumnData::I32(v) => *v.get(i)? as f64,
            ColumnData::U32(v) => *v.get(i)? as f64,
            ColumnData::I64(v) => *v.get(i)? as f64,
            ColumnData::U64(v) => *v.get(i)? as f64,
            ColumnData::F32(v) => *v.get(i)? as f64,
            ColumnData::F64(v) => *v.get(i)?,
        })
    }

    /// Bytes the scalars take.
    pub fn byte_len(&self) -> usize {
        use std::mem::size_of_val;
        match self {
            ColumnData::I8(v) => size_of_val(v.as_slice()),
            ColumnData::U8(v) => size_of_val(v.as_slice()),
            ColumnData::I16(v) => size_of_val(v.as_slice()),
            ColumnData::U16(v) => size_of_val(v.as_slice()),
            ColumnData::I32(v) => size_of_val(v.as_slice()),
            ColumnData::U32(v) => size_of_val(v.as_slice()),
            ColumnData::I64(v) => size_of_val(v.as_slice()),
            ColumnData::U64(v) => size_of_val(v.as_slice()),
            ColumnData::F32(v) => size_of_val(v.as_slice()),
            ColumnData::F64(v) => size_of_val(v.as_slice()),
        }
    }

    /// Reserves room for `additional` more scalars.
    pub fn reserve(&mut self, additional: usize) {
        match self {
            ColumnData::I8(v) => v.reserve_exact(additional),
            ColumnData::U8(v) => v.reserve_exact(additional),
            ColumnData::I16(v) => v.reserve_exact(additional),
            ColumnData::U16(v) => v.reserve_exact(additional),
            ColumnData::I32(v) => v.reserve_exact(additional),
            ColumnData::U32(v) => v.reserve_exact(additional),
            ColumnData::I64(v) => v.reserve_exact(additional),
            ColumnData::U64(v) => v.reserve_exact(additional),
            ColumnData::F32(v) => v.reserve_exact(additional),
            ColumnData::F64(v) => v.reserve_exact(additional),
        }
    }

    /// Appends `other`'s scalars; `false` (and nothing appended) when its type differs.
    pub fn append(&mut self, other: &ColumnData) -> bool {
        match (self, other) {
            (ColumnData::I8(a), ColumnData::I8(b)) => a.extend_from_slice(b),
            (ColumnData::U8(a), ColumnData::U8(b)) => a.extend_from_slice(b),
            (ColumnData::I16(a), ColumnData::I16(b)) => a.extend_from_slice(b),
            (ColumnData::U16(a), ColumnData::U16(b)) => a.extend_from_slice(b),
            (ColumnData::I32(a), ColumnData::I32(b)) => a.extend_from_slice(b),
            (ColumnData::U32(a), ColumnData::U32(b)) => a.extend_from_slice(b),
            (ColumnData::I64(a), ColumnData::I64(b)) => a.extend_from_slice(b),
            (ColumnData::U64(a), ColumnData::U64(b)) => a.extend_from_slice(b),
            (ColumnData::F32(a), ColumnData::F32(b)) => a.extend_from_slice(b),
            (ColumnData::F64(a), ColumnData::F64(b)) => a.extend_from_slice(b),
            _ => return false,
        }
        true
    }

    /// Keeps the scalars of the points in `indices` (each point holds `count` scalars).
    pub fn select(&self, indices: &[usize], count: usize) -> ColumnData {
        self.gather(indices.iter().copied(), indices.len(), count)
    }

    /// Keeps the scalars of the `len` points `at` yields.
    fn gather(&self, at: impl Iterator<Item = usize>, len: usize, count: usize) -> ColumnData {
        fn pick<T: Copy>(v: &[T], at: impl Iterator<Item = usize>, n: usize, c: usize) -> Vec<T> {
            let mut out = Vec::with_capacity(n * c);
            for i in at {
                out.extend_from_slice(&v[i * c..(i + 1) * c]);
            }
            out
        }
        match self {
            ColumnData::I8(v) => ColumnData::I8(pick(v, at, len, count)),
            ColumnData::U8(v) => ColumnData::U8(pick(v, at, len, count)),
            ColumnData::I16(v) => ColumnData::I16(pick(v, at, len, count)),
            ColumnData::U16(v) => ColumnData::U16(pick(v, at, len, count)),
            ColumnData::I32(v) => ColumnData::I32(pick(v, at, len, count)),
            ColumnData::U32(v) => ColumnData::U32(pick(v, at, len, count)),
            ColumnData::I64(v) => ColumnData::I64(pick(v, at, len, count)),
            ColumnData::U64(v) => ColumnData::U64(pick(v, at, len, count)),
            ColumnData::F32(v) => ColumnData::F32(pick(v, at, len, count)),
            ColumnData::F64(v) => ColumnData::F64(pick(v, at, len, count)),
        }
    }
}

/// An extra per-point field carried through the pipeline unchanged.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    /// Field name as in the file (`ring`, `timestamp`, ...).
    pub name: String,
    /// Scalars per point (PCD's `COUNT`).
    pub count: usize,
    /// `points × count` scalars, point-major.
    pub data: ColumnData,
}

/// A point cloud: positions and optional attributes of equal length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Positions in metres; `NaN` marks an invalid return.
    pub points: Vec<[f32; 3]>,
    /// Unit normals, one per point, when computed or read.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Surface variation per point (PCL's `curvature`).
    pub curvature: Option<Vec<f32>>,
    /// Return intensity per point.
    pub intensity: Option<Vec<f32>>,
    /// Colour per point, packed `0xAARRGGBB` as PCL's `rgba`.
    pub rgb: Option<Vec<u32>>,
    /// Per-point label (cluster or class index, `-1` for none).
    pub labels: Option<Vec<i32>>,
    /// Columns of an organized cloud; equals the point count when unorganized.
    pub width: usize,
    /// Rows of an organized cloud; `1` when unorganized.
    pub height: usize,
    /// Sensor pose the points were captured from.
    pub viewpoint: Viewpoint,
    /// Fields not mapped to a named attribute, carried through.
    pub extra: Vec<Column>,
}

impl PointCloud {
    /// An unorganized cloud of the given positions and no attributes.
    pub fn from_points(points: Vec<[f32; 3]>) -> Self {
        let width = points.len();
        PointCloud {
            points,
            width,
            height: 1,
            ..Default::default()
        }
    }

    /// Number of points, invalid ones included.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Bytes its per-point data takes (positions, attributes and extra columns).
    pub fn byte_len(&self) -> usize {
        fn bytes<T>(v: &Option<Vec<T>>) -> usize {
            v.as_deref().map_or(0, std::mem::size_of_val)
        }
        std::mem::size_of_val(self.points.as_slice())
            + bytes(&self.normals)
            + bytes(&self.curvature)
            + bytes(&self.intensity)
            + bytes(&self.rgb)
            + bytes(&self.labels)
            + self.extra.iter().map(|c| c.data.byte_len()).sum::<usize>()
    }

    /// True when the cloud keeps its sensor layout (`height > 1`).
    pub fn is_organized(&self) -> bool {
        self.height > 1
    }

    /// Number of points whose three coordinates are finite.
    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| is_finite(p)).count()
    }

    /// Indices of the points whose three coordinates are finite.
    pub fn valid_indices(&self) -> Vec<usize> {
        (0..self.points.len())
            .filter(|&i| is_finite(&self.points[i]))
            .collect()
    }

    /// Whether each point's three coordinates are finite.
    pub fn valid_mask(&self) -> Vec<bool> {
        self.points.iter().map(is_finite).collect()
    }

    /// A new unorganized cloud of the points at `indices`, with every attribute.
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        self.gather(|| indices.iter().copied(), indices.len())
    }

    /// A new unorganized cloud of the points whose flag in `keep` is set (flags past the
    /// last point ignored), with every attribute. The flags cost a byte per point where
    /// [`select`](Self::select)'s indices cost eight: the way to filter a large cloud.
    pub fn select_mask(&self, keep: &[bool]) -> PointCloud {
        let keep = &keep[..keep.len().min(self.points.len())];
        let at = || keep.iter().enumerate().filter_map(|(i, &k)| k.then_some(i));
        self.gather(at, keep.iter().filter(|&&k| k).count())
    }

    /// The cloud of the `len` points each call of `at` yields.
    fn gather<I: Iterator<Item = usize>>(&self, at: impl Fn() -> I, len: usize) -> PointCloud {
        fn pick<T: Copy, I: Iterator<Item = usize>>(
            v: &Option<Vec<T>>,
            at: I,
            len: usize,
        ) -> Option<Vec<T>> {
            v.as_ref().map(|v| {
                let mut out = Vec::with_capacity(len);
                out.extend(at.map(|i| v[i]));
                out
            })
        }
        let mut points = Vec::with_capacity(len);
        points.extend(at().map(|i| self.points[i]));
        PointCloud {
            points,
            normals: pick(&self.normals, at(), len),
            curvature: pick(&self.curvature, at(), len),
            intensity: pick(&self.intensity, at(), len),
            rgb: pick(&self.rgb, at(), len),
            labels: pick(&self.labels, at(), len),
            width: len,
            height: 1,
            viewpoint: self.viewpoint,
            extra: self
                .extra
                .iter()
                .map(|c| Column {
                    name: c.name.clone(),
                    count: c.count,
                    data: c.data.gather(at(), len, c.count),
                })
                .collect(),
        }
    }

    /// Checks that every attribute has one entry per point and that
    /// `width × height` equals the point count.
    pub fn check_consistent(&self) -> Result<(), String> {
        let n = self.points.len();
        if self.width * self.height != n {
            return Err(format!(
                "width × height = {} × {} but the cloud has {n} points",
                self.width, self.height
            ));
        }
        let lens = [
            ("normals", self.normals.as_ref().map(Vec::len)),
            ("curvature", self.curvature.as_ref().map(Vec::len)),
            ("intensity", self.intensity.as_ref().map(Vec::len)),
            ("rgb", self.rgb.as_ref().map(Vec::len)),
            ("labels", self.labels.as_ref().map(Vec::len)),
        ];
        for (name, len) in lens {
            if let Some(len) = len
                && len != n
            {
                return Err(format!("{name} has {len} entries for {n} points"));
            }
        }
        for c in &self.extra {
            if c.data.len() != n * c.count {
                return Err(format!(
                    "field `{}` has {} scalars for {n} points × count {}",
                    c.name,
                    c.data.len(),
                    c.count
                ));
            }
        }
        Ok(())
    }

    /// The axis-aligned bounds `(min, max)` of the finite points, if any.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut it = self.points.iter().filter(|p| is_finite(p));
        let first = *it.next()?;
        let (mut lo, mut hi) = (first, first);
        for p in it {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some((lo, hi))
    }
}

/// True when all three coordinates are finite.
#[inline]
pub fn is_finite(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn select_keeps_attributes_and_extra_columns() {
        let mut c =
            PointCloud::from_points(vec![[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        c.labels = Some(vec![7, 8, 9]);
        c.extra.push(Column {
            name: "ring".into(),
            count: 2,
            data: ColumnData::U16(vec![1, 2, 3, 4, 5, 6]),
        });
        let s = c.select(&[2, 0]);
        assert_eq!(s.points, vec![[4.0, 5.0, 6.0], [0.0, 0.0, 0.0]]);
        assert_eq!(s.labels, Some(vec![9, 7]));
        assert_eq!(s.extra[0].data, ColumnData::U16(vec![5, 6, 1, 2]));
        assert!(s.check_consistent().is_ok());
    }

    #[test]
    fn select_mask_keeps_what_select_keeps() {
        let mut c =
            PointCloud::from_points(vec![[0.0; 3], [f32::NAN, 1.0, 1.0], [2.0; 3], [3.0; 3]]);
        c.intensity = Some(vec![0.5, 1.5, 2.5, 3.5]);
        c.extra.push(Column {
            name: "ring".into(),
            count: 2,
            data: ColumnData::U16(vec![1, 2, 3, 4, 5, 6, 7, 8]),
        });
        assert_eq!(c.valid_mask(), vec![true, false, true, true]);
        let m = c.select_mask(&[true, false, false, true]);
        assert_eq!(m, c.select(&[0, 3]));
        assert_eq!(m.extra[0].data, ColumnData::U16(vec![1, 2, 7, 8]));
        assert_eq!(m.byte_len(), 2 * 12 + 2 * 4 + 4 * 2);
        assert!(m.check_consistent().is_ok());
        // Flags past the last point are ignored; missing ones count as unset.
        assert_eq!(
            c.select_mask(&[false, false, true, false, true]),
            c.select(&[2])
        );
        assert_eq!(c.select_mask(&[true]), c.select(&[0]));
    }

    #[test]
    fn bounds_and_valid_count_skip_nan() {
        let c = PointCloud::from_points(vec![
            [f32::NAN, 0.0, 0.0],
            [1.0, -2.0, 3.0],
            [0.0, 5.0, -6.0],
        ]);
        assert_eq!(c.valid_count(), 2);
        assert_eq!(c.bounds(), Some(([0.0, -2.0, -6.0], [1.0, 5.0, 3.0])));
        assert_eq!(PointCloud::from_points(vec![[f32::NAN; 3]]).bounds(), None);
    }

    #[test]
    fn inconsistent_lengths_are_reported() {
        let mut c = PointCloud::from_points(vec![[0.0; 3]; 4]);
        c.height = 2;
        assert!(c.check_consistent().unwrap_err().contains("4 × 2"));
        c.width = 2;
        assert!(c.check_consistent().is_ok());
        c.intensity = Some(vec![1.0]);
        assert!(c.check_consistent().unwrap_err().contains("intensity"));
    }
}
