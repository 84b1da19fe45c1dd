//! The input vector of a learner: the descriptors and scalar features named in
//! `features`, concatenated in the order given.
//!
//! A name is looked up among the object's descriptors first, then among its scalar
//! features (one value). A descriptor may hold several vectors (one per region, as
//! OUR-CVFH gives); an object then has several *views*: view `r` concatenates vector `r`
//! of every multi-vector descriptor with the single vector of the others. All multi-vector
//! descriptors of an object must agree on the region count.

use flow_core::learn::FeatureSlot;
use flow_core::prelude::*;
use serde::Serialize;

/// How the views of an object with several region descriptors become inputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Regions {
    /// One input per object: the mean of its views.
    #[default]
    Mean,
    /// Every view is an input (a training sample); an object's class scores are the mean
    /// over its views.
    Each,
}

/// The named inputs of a learner, in order.
#[derive(Clone, Debug, PartialEq)]
pub struct InputSpec {
    /// Descriptor or feature names, concatenated in this order.
    pub names: Vec<String>,
}

/// Checks a `features` list: not empty, no blank or repeated name.
pub fn validate_features(names: &[String]) -> Vec<ParamIssue> {
    let mut out = Vec::new();
    if names.is_empty() {
        out.push(ParamIssue::new(
            "features",
            "name at least one descriptor or feature (e.g. [vfh, esf])",
        ));
    }
    for (i, n) in names.iter().enumerate() {
        if n.trim().is_empty() {
            out.push(ParamIssue::new("features", format!("entry {i} is empty")));
        } else if names[..i].contains(n) {
            out.push(ParamIssue::new("features", format!("`{n}` is named twice")));
        }
    }
    out
}

/// An object's inputs: its views and the length each name contributed.
#[derive(Clone, Debug, PartialEq)]
pub struct Assembled {
    /// One vector per view (at least one).
    pub views: Vec<Vec<f32>>,
    /// Length per name, in the order of [`InputSpec::names`].
    pub lens: Vec<usize>,
}

impl InputSpec {
    /// The spec of these names.
    pub fn new(names: Vec<String>) -> InputSpec {
        InputSpec { names }
    }

    /// The feature slots of an input whose blocks have these lengths.
    pub fn slots(&self, lens: &[usize]) -> Vec<FeatureSlot> {
        self.names
            .iter()
            .zip(lens)
            .map(|(name, &len)| FeatureSlot {
                name: name.clone(),
                len,
            })
            .collect()
    }

    /// The views of `object`. Errors name the missing descriptor, a region-count
    /// disagreement, an empty or non-finite descriptor.
    pub fn assemble(&self, object: &Object) -> Result<Assembled, String> {
        let mut blocks: Vec<&[Vec<f32>]> = Vec::with_capacity(self.names.len());
        let mut scalars: Vec<[f32; 1]> = Vec::new();
        // Scalars are stored first so their slices can be borrowed afterwards.
        for name in &self.names {
            if !object.descriptors.contains_key(name) {
                match object.features.get(name) {
                    Some(v) => scalars.push([*v as f32]),
                    None => return Err(missing(object, name)),
                }
            }
        }
        let scalar_rows: Vec<Vec<Vec<f32>>> = scalars.iter().map(|s| vec![s.to_vec()]).collect();
        let mut next_scalar = 0;
        for name in &self.names {
            match object.descriptors.get(name) {
                Some(d) => blocks.push(d.as_slice()),
                None => {
                    blocks.push(scalar_rows[next_scalar].as_slice());
                    next_scalar += 1;
                }
            }
        }
        let mut regions = 1usize;
        for (name, b) in self.names.iter().zip(&blocks) {
            if b.is_empty() {
                return Err(format!("descriptor `{name}` of the object holds no vector"));
            }
            if b.len() > 1 {
                if regions > 1 && b.len() != regions {
                    return Err(format!(
                        "descriptor `{name}` has {} regions, another named descriptor {regions}",
                        b.len()
                    ));
                }
                regions = b.len();
            }
        }
        let mut lens = Vec::with_capacity(blocks.len());
        for (name, b) in self.names.iter().zip(&blocks) {
            let len = b[0].len();
            if let Some(v) = b.iter().find(|v| v.len() != len) {
                return Err(format!(
                    "descriptor `{name}` has vectors of {len} and {} values",
                    v.len()
                ));
            }
            if len == 0 {
                return Err(format!("descriptor `{name}` is empty"));
            }
            if b.iter().flatten().any(|x| !x.is_finite()) {
                return Err(format!("descriptor `{name}` holds a non-finite value"));
            }
            lens.push(len);
        }
        let total: usize = lens.iter().sum();
        let views = (0..regions)
            .map(|r| {
                let mut v = Vec::with_capacity(total);
                for b in &blocks {
                    v.extend_from_slice(&b[if b.len() > 1 { r } else { 0 }]);
                }
                v
            })
            .collect();
        Ok(Assembled { views, lens })
    }
}

fn missing(object: &Object, name: &str) -> String {
    let have: Vec<&str> = object
        .descriptors
        .keys()
        .chain(object.features.keys())
        .map(String::as_str)
        .collect();
    format!(
        "the object has no descriptor or feature `{name}` (it has: {}); put the node that \
         computes it (describe.{name}?) before this one",
        if have.is_empty() {
            "none".to_string()
        } else {
            have.join(", ")
        }
    )
}

/// The views reduced as `regions` says: the mean view, or every view.
pub fn reduce(views: Vec<Vec<f32>>, regions: Regions) -> Vec<Vec<f32>> {
    if regions == Regions::Each || views.len() <= 1 {
        return views;
    }
    let n = views.len() as f32;
    let mut mean = vec![0f32; views[0].len()];
    for v in &views {
        for (m, x) in mean.iter_mut().zip(v) {
            *m += x;
        }
    }
    for m in &mut mean {
        *m /= n;
    }
    vec![mean]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj() -> Object {
        let mut o = Object::default();
        o.descriptors.insert("vfh".into(), vec![vec![1.0, 2.0]]);
        o.descriptors
            .insert("cvfh".into(), vec![vec![3.0], vec![4.0], vec![5.0]]);
        o.features.insert("height_m".into(), 0.5);
        o
    }

    #[test]
    fn views_concatenate_in_the_given_order() {
        let spec = InputSpec::new(vec!["height_m".into(), "vfh".into(), "cvfh".into()]);
        let a = spec.assemble(&obj()).unwrap();
        assert_eq!(a.lens, vec![1, 2, 1]);
        assert_eq!(
            a.views,
            vec![
                vec![0.5, 1.0, 2.0, 3.0],
                vec![0.5, 1.0, 2.0, 4.0],
                vec![0.5, 1.0, 2.0, 5.0]
            ]
        );
        assert_eq!(
            reduce(a.views.clone(), Regions::Mean),
            vec![vec![0.5, 1.0, 2.0, 4.0]]
        );
        assert_eq!(reduce(a.views, Regions::Each).len(), 3);
        let slots = spec.slots(&a.lens);
        assert_eq!(slots[1].name, "vfh");
        assert_eq!(slots[1].len, 2);
    }

    #[test]
    fn problems_are_named() {
        let spec = InputSpec::new(vec!["esf".into()]);
        let e = spec.assemble(&obj()).unwrap_err();
        assert!(e.contains("`esf`") && e.contains("vfh"), "{e}");
        let mut o = obj();
        o.descriptors.insert("bad".into(), vec![vec![f32::NAN]]);
        let e = InputSpec::new(vec!["bad".into()]).assemble(&o).unwrap_err();
        assert!(e.contains("non-finite"), "{e}");
        o.descriptors
            .insert("two".into(), vec![vec![1.0], vec![2.0]]);
        let e = InputSpec::new(vec!["cvfh".into(), "two".into()])
            .assemble(&o)
            .unwrap_err();
        assert!(e.contains("regions"), "{e}");
        assert_eq!(validate_features(&[]).len(), 1);
        assert_eq!(validate_features(&["a".into(), "a".into()]).len(), 1);
    }
}
