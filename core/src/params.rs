//! Parameter schemas: what `flow plugins` shows, and the checks made before a run.
//!
//! A plugin's parameter struct derives `JsonSchema`; its schema gives each field's
//! type, default, range (`minimum`/`maximum`), unit (the `unit` keyword) and doc.
//! [`check_params`] checks a graph's parameters against it, field by field, so that
//! every mistake is reported with its own position, not only serde's first one.

use serde::Serialize;
use serde_json::{Map, Value as Json};

use crate::diag::{Loc, did_you_mean};
use crate::svalue::{SKind, SValue};

/// One parameter as `flow plugins` lists it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ParamField {
    /// Field name.
    pub name: String,
    /// Type in words (`number`, `integer`, `one of a|b`, `list of 2 numbers`).
    #[serde(rename = "type")]
    pub ty: String,
    /// Whether the graph must give it.
    pub required: bool,
    /// The default, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default: Option<Json>,
    /// Smallest allowed value.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    /// Largest allowed value.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    /// Unit (`m`, `deg`, ...), if the value has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// The field's doc comment.
    pub doc: String,
}

/// The JSON schema of a parameter struct.
pub fn schema_of<P: schemars::JsonSchema>() -> Json {
    serde_json::to_value(schemars::schema_for!(P)).unwrap_or(Json::Null)
}

/// The fields of a parameter schema, in declaration order.
pub fn fields(schema: &Json) -> Vec<ParamField> {
    let required: Vec<&str> = schema
        .get("required")
        .and_then(Json::as_array)
        .map(|r| r.iter().filter_map(Json::as_str).collect())
        .unwrap_or_default();
    let Some(props) = schema.get("properties").and_then(Json::as_object) else {
        return Vec::new();
    };
    props
        .iter()
        .map(|(name, p)| {
            let r = resolve(schema, p);
            ParamField {
                name: name.clone(),
                ty: describe(schema, p),
                required: required.contains(&name.as_str()),
                default: p.get("default").or_else(|| r.get("default")).cloned(),
                min: num(p, r, "minimum").or_else(|| num(p, r, "exclusiveMinimum")),
                max: num(p, r, "maximum").or_else(|| num(p, r, "exclusiveMaximum")),
                unit: p
                    .get("unit")
                    .or_else(|| r.get("unit"))
                    .and_then(Json::as_str)
                    .map(str::to_string),
                doc: p
                    .get("description")
                    .or_else(|| r.get("description"))
                    .and_then(Json::as_str)
                    .unwrap_or("")
                    .to_string(),
            }
        })
        .collect()
}

fn num(p: &Json, r: &Json, key: &str) -> Option<f64> {
    p.get(key).or_else(|| r.get(key)).and_then(Json::as_f64)
}

/// Follows a `$ref` into the root schema's `$defs`.
fn resolve<'a>(root: &'a Json, s: &'a Json) -> &'a Json {
    let mut s = s;
    for _ in 0..8 {
        match s.get("$ref").and_then(Json::as_str) {
            Some(r) => {
                let name = r.rsplit('/').next().unwrap_or(r);
                match root.get("$defs").and_then(|d| d.get(name)) {
                    Some(def) => s = def,
                    None => return s,
                }
            }
            None => return s,
        }
    }
    s
}

fn types_of(s: &Json) -> Vec<&str> {
    match s.get("type") {
        Some(Json::String(t)) => vec![t.as_str()],
        Some(Json::Array(ts)) => ts.iter().filter_map(Json::as_str).collect(),
        _ => Vec::new(),
    }
}

fn branches(s: &Json) -> Option<&Vec<Json>> {
    s.get("oneOf")
        .or_else(|| s.get("anyOf"))
        .and_then(Json::as_array)
}

/// The allowed constants of an enumeration schema, if it is one.
fn choices(root: &Json, s: &Json) -> Option<Vec<Json>> {
    let s = resolve(root, s);
    if let Some(e) = s.get("enum").and_then(Json::as_array) {
        return Some(e.clone());
    }
    if let Some(c) = s.get("const") {
        return Some(vec![c.clone()]);
    }
    let mut all = Vec::new();
    for b in branches(s)? {
        all.extend(choices(root, b)?);
    }
    Some(all)
}

/// The type of a schema in words.
pub fn describe(root: &Json, s: &Json) -> String {
    let s = resolve(root, s);
    if let Some(c) = choices(root, s) {
        let names: Vec<String> = c
            .iter()
            .map(|v| v.as_str().map_or(v.to_string(), str::to_string))
            .collect();
        return format!("one of {}", names.join("|"));
    }
    if let Some(b) = branches(s) {
        let parts: Vec<String> = b.iter().map(|b| describe(root, b)).collect();
        return parts.join(" or ");
    }
    let words: Vec<String> = types_of(s)
        .into_iter()
        .map(|t| match t {
            "array" => {
                let item = s
                    .get("items")
                    .map_or("value".to_string(), |i| describe(root, i));
                match (s.get("minItems"), s.get("maxItems")) {
                    (Some(a), Some(b)) if a == b => format!("list of {a} {item}"),
                    _ => format!("list of {item}"),
                }
            }
            "object" => "map".to_string(),
            other => other.to_string(),
        })
        .collect();
    if words.is_empty() {
        "value".to_string()
    } else {
        words.join(" or ")
    }
}

/// A problem with one parameter: where, which field, what, and a hint.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamProblem {
    /// Where the offending key or value stands (or the params map, for a missing field).
    pub loc: Loc,
    /// The parameter.
    pub field: String,
    /// What is wrong.
    pub message: String,
    /// A hint, if any.
    pub help: Option<String>,
}

/// Checks a graph's `params` map against a plugin's schema; every problem is returned.
pub fn check_params(schema: &Json, params: &SValue) -> Vec<ParamProblem> {
    let mut out = Vec::new();
    let entries = match &params.kind {
        SKind::Map(e) => e.as_slice(),
        SKind::Null => &[],
        _ => {
            out.push(ParamProblem {
                loc: params.loc,
                field: "params".into(),
                message: format!(
                    "`params` must be a map of parameter names to values, not {}",
                    params.kind_name()
                ),
                help: None,
            });
            return out;
        }
    };
    let empty = Map::new();
    let props = schema
        .get("properties")
        .and_then(Json::as_object)
        .unwrap_or(&empty);
    for e in entries {
        match props.get(&e.key) {
            None => {
                let names = props.keys().map(String::as_str);
                let help = match did_you_mean(&e.key, names) {
                    Some(s) => Some(format!("did you mean `{s}`?")),
                    None if props.is_empty() => Some("this plugin takes no parameters".to_string()),
                    None => Some(format!(
                        "the parameters are: {}",
                        props
                            .keys()
                            .map(|k| format!("`{k}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )),
                };
                out.push(ParamProblem {
                    loc: e.loc,
                    field: e.key.clone(),
                    message: format!("unknown parameter `{}`", e.key),
                    help,
                });
            }
            Some(p) => {
                if let Err(message) = check_value(schema, p, &e.value) {
                    let f = fields_one(schema, &e.key, p);
                    let help = range_help(&f);
                    out.push(ParamProblem {
                        loc: if e.value.loc.is_known() {
                            e.value.loc
                        } else {
                            e.loc
                        },
                        field: e.key.clone(),
                        message,
                        help,
                    });
                }
            }
        }
    }
    let required = schema.get("required").and_then(Json::as_array);
    for r in required.into_iter().flatten().filter_map(Json::as_str) {
        if !entries.iter().any(|e| e.key == r) {
            let f = props.get(r).map(|p| fields_one(schema, r, p));
            out.push(ParamProblem {
                loc: params.loc,
                field: r.to_string(),
                message: format!(
                    "missing parameter `{r}` ({})",
                    f.as_ref().map_or("value".to_string(), |f| f.ty.clone())
                ),
                help: f.and_then(|f| (!f.doc.is_empty()).then_some(f.doc)),
            });
        }
    }
    out
}

fn fields_one(root: &Json, name: &str, p: &Json) -> ParamField {
    let mut tmp = Map::new();
    tmp.insert(name.to_string(), p.clone());
    let mut s = root.clone();
    if let Some(o) = s.as_object_mut() {
        o.insert("properties".into(), Json::Object(tmp));
    }
    fields(&s).pop().unwrap_or(ParamField {
        name: name.into(),
        ty: "value".into(),
        required: false,
        default: None,
        min: None,
        max: None,
        unit: None,
        doc: String::new(),
    })
}

fn range_help(f: &ParamField) -> Option<String> {
    let unit = f.unit.as_deref().map_or(String::new(), |u| format!(" {u}"));
    let range = match (f.min, f.max) {
        (Some(a), Some(b)) => format!("allowed: {} in [{a}, {b}]{unit}", f.ty),
        (Some(a), None) => format!("allowed: {} ≥ {a}{unit}", f.ty),
        (None, Some(b)) => format!("allowed: {} ≤ {b}{unit}", f.ty),
        (None, None) => format!("allowed: {}{unit}", f.ty),
    };
    Some(match &f.default {
        Some(d) => format!("{range}; default {d}"),
        None => range,
    })
}

/// Checks one value against one schema; the error says what was expected and what came.
pub fn check_value(root: &Json, s: &Json, v: &SValue) -> Result<(), String> {
    let s = resolve(root, s);
    if let Some(c) = choices(root, s) {
        let j = v.to_json();
        if c.contains(&j) {
            return Ok(());
        }
        let names: Vec<String> = c
            .iter()
            .map(|v| format!("`{}`", v.as_str().map_or(v.to_string(), str::to_string)))
            .collect();
        return Err(format!(
            "expected one of {}, got {}",
            names.join(", "),
            v.render()
        ));
    }
    if let Some(b) = branches(s) {
        if b.iter().any(|b| check_value(root, b, v).is_ok()) {
            return Ok(());
        }
        return Err(format!(
            "expected {}, got {}",
            describe(root, s),
            v.render()
        ));
    }
    let types = types_of(s);
    if types.is_empty() {
        return Ok(());
    }
    let fits = |t: &str| {
        matches!(
            (t, &v.kind),
            ("null", SKind::Null)
                | ("boolean", SKind::Bool(_))
                | ("integer", SKind::Int(_))
                | ("number", SKind::Int(_) | SKind::Float(_))
                | ("string", SKind::Str(_))
                | ("array", SKind::Seq(_))
                | ("object", SKind::Map(_))
        )
    };
    if !types.iter().any(|t| fits(t)) {
        return Err(format!(
            "expected {}, got {} {}",
            describe(root, s),
            v.kind_name(),
            v.render()
        ));
    }
    let x = match v.kind {
        SKind::Int(i) => Some(i as f64),
        SKind::Float(f) => Some(f),
        _ => None,
    };
    if let Some(x) = x {
        let unit = s
            .get("unit")
            .and_then(Json::as_str)
            .map_or(String::new(), |u| format!(" {u}"));
        let bound = |k: &str| s.get(k).and_then(Json::as_f64);
        if let Some(m) = bound("minimum").filter(|m| x < *m) {
            return Err(format!("{} is below the minimum {m}{unit}", v.render()));
        }
        if let Some(m) = bound("exclusiveMinimum").filter(|m| x <= *m) {
            return Err(format!("{} must be greater than {m}{unit}", v.render()));
        }
        if let Some(m) = bound("maximum").filter(|m| x > *m) {
            return Err(format!("{} is above the maximum {m}{unit}", v.render()));
        }
        if let Some(m) = bound("exclusiveMaximum").filter(|m| x >= *m) {
            return Err(format!("{} must be less than {m}{unit}", v.render()));
        }
    }
    if let SKind::Seq(items) = &v.kind {
        let n = items.len() as u64;
        let lo = s.get("minItems").and_then(Json::as_u64);
        let hi = s.get("maxItems").and_then(Json::as_u64);
        if lo.is_some_and(|lo| n < lo) || hi.is_some_and(|hi| n > hi) {
            return Err(format!(
                "expected {}, got {n} items {}",
                describe(root, s),
                v.render()
            ));
        }
        if let Some(item) = s.get("items") {
            for (i, it) in items.iter().enumerate() {
                check_value(root, item, it).map_err(|m| format!("item {i}: {m}"))?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::svalue::parse_yaml;
    use schemars::JsonSchema;
    use serde::Deserialize;

    #[derive(Deserialize, JsonSchema)]
    #[serde(rename_all = "lowercase")]
    #[allow(dead_code)]
    enum Orient {
        Viewpoint,
        None,
    }

    /// Test parameters.
    #[derive(Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct P {
        /// Neighbourhood radius.
        #[schemars(range(min = 0.0, max = 1.0), extend("unit" = "m"))]
        #[serde(default = "default_eps")]
        eps_m: f64,
        /// Minimum points.
        #[schemars(range(min = 1))]
        min_points: u32,
        /// Orientation.
        #[serde(default)]
        orient: Option<Orient>,
        /// Ranges.
        #[serde(default)]
        x: Option<[f64; 2]>,
    }

    fn default_eps() -> f64 {
        0.008
    }

    #[test]
    fn fields_carry_type_default_range_unit_and_doc() {
        let s = schema_of::<P>();
        let f = fields(&s);
        let eps = f.iter().find(|f| f.name == "eps_m").unwrap();
        assert_eq!(eps.ty, "number");
        assert_eq!(eps.default, Some(serde_json::json!(0.008)));
        assert_eq!((eps.min, eps.max), (Some(0.0), Some(1.0)));
        assert_eq!(eps.unit.as_deref(), Some("m"));
        assert_eq!(eps.doc, "Neighbourhood radius.");
        let mp = f.iter().find(|f| f.name == "min_points").unwrap();
        assert!(mp.required);
        assert_eq!(mp.ty, "integer");
    }

    #[test]
    fn every_problem_is_found_with_its_position() {
        let s = schema_of::<P>();
        let v = parse_yaml("{epsilon: 1, eps_m: 2.0, orient: sideways, x: [1, two]}").unwrap();
        let probs = check_params(&s, &v);
        let msgs: Vec<String> = probs
            .iter()
            .map(|p| format!("{}: {}", p.field, p.message))
            .collect();
        assert_eq!(probs.len(), 5, "{msgs:?}");
        assert!(msgs[0].contains("unknown parameter `epsilon`"));
        assert_eq!(probs[0].help.as_deref(), Some("did you mean `eps_m`?"));
        assert!(msgs[1].contains("above the maximum 1 m"), "{msgs:?}");
        assert!(probs[1].help.as_deref().unwrap().contains("[0, 1] m"));
        assert!(msgs[2].contains("sideways"), "{msgs:?}");
        assert!(msgs[3].contains("item 1"), "{msgs:?}");
        assert!(
            msgs[4].contains("missing parameter `min_points`"),
            "{msgs:?}"
        );
        assert_eq!(probs[1].loc, Loc::new(1, 21));
    }

    #[test]
    fn good_params_pass() {
        let s = schema_of::<P>();
        let v = parse_yaml("{min_points: 40, orient: viewpoint, x: [-0.1, 0.1]}").unwrap();
        assert!(check_params(&s, &v).is_empty());
    }
}
