//! A value tree that remembers where each value stood in its file.
//!
//! Graph files are parsed into [`SValue`] first (YAML through serde-saphyr, whose
//! `Spanned` gives exact positions; RON through `ron`, positions found afterwards by
//! a scan of the text), so that the checker can name `file:line:column` for every key.

use std::fmt;

use serde::de::{self, Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};

use crate::diag::Loc;

/// A parsed value and where it starts.
#[derive(Clone, Debug, PartialEq)]
pub struct SValue {
    /// Where the value starts.
    pub loc: Loc,
    /// The value.
    pub kind: SKind,
}

/// A map entry: key, where the key stands, value.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// The key as text.
    pub key: String,
    /// Where the key stands.
    pub loc: Loc,
    /// The value.
    pub value: SValue,
}

/// The kinds of value a graph file holds.
#[derive(Clone, Debug, PartialEq)]
pub enum SKind {
    /// `null`, `~` or an absent RON option.
    Null,
    /// `true` / `false`.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// A string (or a RON identifier / enum variant).
    Str(String),
    /// A list.
    Seq(Vec<SValue>),
    /// A map, in file order.
    Map(Vec<Entry>),
}

impl SValue {
    /// A value with no known location.
    pub fn new(kind: SKind) -> SValue {
        SValue {
            loc: Loc::default(),
            kind,
        }
    }

    /// An empty map.
    pub fn empty_map() -> SValue {
        SValue::new(SKind::Map(Vec::new()))
    }

    /// The entry of a map with the given key.
    pub fn get(&self, key: &str) -> Option<&Entry> {
        match &self.kind {
            SKind::Map(entries) => entries.iter().find(|e| e.key == key),
            _ => None,
        }
    }

    /// The string, if the value is one.
    pub fn as_str(&self) -> Option<&str> {
        match &self.kind {
            SKind::Str(s) => Some(s),
            _ => None,
        }
    }

    /// A short name of the kind, for messages (`a string`, `a list`, ...).
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            SKind::Null => "null",
            SKind::Bool(_) => "a boolean",
            SKind::Int(_) => "an integer",
            SKind::Float(_) => "a number",
            SKind::Str(_) => "a string",
            SKind::Seq(_) => "a list",
            SKind::Map(_) => "a map",
        }
    }

    /// The value as JSON, for deserializing parameter structs.
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value as J;
        match &self.kind {
            SKind::Null => J::Null,
            SKind::Bool(b) => J::Bool(*b),
            SKind::Int(i) => J::from(*i),
            SKind::Float(f) => serde_json::Number::from_f64(*f).map_or(J::Null, J::Number),
            SKind::Str(s) => J::String(s.clone()),
            SKind::Seq(v) => J::Array(v.iter().map(SValue::to_json).collect()),
            SKind::Map(m) => J::Object(
                m.iter()
                    .map(|e| (e.key.clone(), e.value.to_json()))
                    .collect(),
            ),
        }
    }

    /// A compact rendering for messages.
    pub fn render(&self) -> String {
        self.to_json().to_string()
    }
}

/// Children are read through this trait so YAML can attach spans and RON cannot.
trait Child<'de>: Deserialize<'de> {
    fn into_svalue(self) -> SValue;
}

/// A YAML child: serde-saphyr's `Spanned` gives its position.
struct YamlChild(serde_saphyr::Spanned<Tree<YamlChild>>);

impl<'de> Deserialize<'de> for YamlChild {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        serde_saphyr::Spanned::<Tree<YamlChild>>::deserialize(d).map(YamlChild)
    }
}

impl<'de> Child<'de> for YamlChild {
    fn into_svalue(self) -> SValue {
        let loc = Loc::new(
            self.0.referenced.line() as u32,
            self.0.referenced.column() as u32,
        );
        SValue {
            loc,
            kind: self.0.value.0,
        }
    }
}

/// A RON child: no position while parsing.
struct PlainChild(Tree<PlainChild>);

impl<'de> Deserialize<'de> for PlainChild {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Tree::<PlainChild>::deserialize(d).map(PlainChild)
    }
}

impl<'de> Child<'de> for PlainChild {
    fn into_svalue(self) -> SValue {
        SValue::new(self.0.0)
    }
}

/// A value whose children are of type `C`.
struct Tree<C>(SKind, std::marker::PhantomData<C>);

impl<'de, C: Child<'de>> Deserialize<'de> for Tree<C> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(TreeVisitor::<C>(std::marker::PhantomData))
            .map(|k| Tree(k, std::marker::PhantomData))
    }
}

struct TreeVisitor<C>(std::marker::PhantomData<C>);

impl<'de, C: Child<'de>> Visitor<'de> for TreeVisitor<C> {
    type Value = SKind;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("any value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<SKind, E> {
        Ok(SKind::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<SKind, E> {
        Ok(SKind::Int(v))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<SKind, E> {
        i64::try_from(v)
            .map(SKind::Int)
            .map_err(|_| E::custom(format!("integer {v} is too large")))
    }
    fn visit_f64<E>(self, v: f64) -> Result<SKind, E> {
        Ok(SKind::Float(v))
    }
    fn visit_str<E>(self, v: &str) -> Result<SKind, E> {
        Ok(SKind::Str(v.to_string()))
    }
    fn visit_string<E>(self, v: String) -> Result<SKind, E> {
        Ok(SKind::Str(v))
    }
    fn visit_char<E>(self, v: char) -> Result<SKind, E> {
        Ok(SKind::Str(v.to_string()))
    }
    fn visit_unit<E>(self) -> Result<SKind, E> {
        Ok(SKind::Null)
    }
    fn visit_none<E>(self) -> Result<SKind, E> {
        Ok(SKind::Null)
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<SKind, D::Error> {
        C::deserialize(d).map(|c| c.into_svalue().kind)
    }
    fn visit_newtype_struct<D: Deserializer<'de>>(self, d: D) -> Result<SKind, D::Error> {
        C::deserialize(d).map(|c| c.into_svalue().kind)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<SKind, A::Error> {
        let mut items = Vec::new();
        while let Some(c) = seq.next_element::<C>()? {
            items.push(c.into_svalue());
        }
        Ok(SKind::Seq(items))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<SKind, A::Error> {
        let mut entries: Vec<Entry> = Vec::new();
        while let Some(k) = map.next_key::<C>()? {
            let k = k.into_svalue();
            let key = match &k.kind {
                SKind::Str(s) => s.clone(),
                other => SValue::new(other.clone()).render(),
            };
            let value = map.next_value::<C>()?.into_svalue();
            if entries.iter().any(|e| e.key == key) {
                return Err(de::Error::custom(format!("duplicate key `{key}`")));
            }
            entries.push(Entry {
                key,
                loc: k.loc,
                value,
            });
        }
        Ok(SKind::Map(entries))
    }
}

/// A syntax error with its position.
#[derive(Clone, Debug)]
pub struct SyntaxError {
    /// Where the parser stopped.
    pub loc: Loc,
    /// The parser's message.
    pub message: String,
}

/// Parses YAML text into a located value tree.
pub fn parse_yaml(text: &str) -> Result<SValue, SyntaxError> {
    // YAML 1.2 booleans only: `y`, `no` or `on` are strings (an id `y` is not `true`).
    let mut options = serde_saphyr::Options::default();
    options.strict_booleans = true;
    match serde_saphyr::from_str_with_options::<YamlChild>(text, options) {
        Ok(v) => Ok(v.into_svalue()),
        Err(e) => {
            let loc = e
                .location()
                .map(|l| Loc::new(l.line() as u32, l.column() as u32))
                .unwrap_or_default();
            let message = without_position(&first_line(&e.to_string()))
                .trim_end_matches(", set DuplicateKeyPolicy in Options if acceptable")
                .to_string();
            Err(SyntaxError { loc, message })
        }
    }
}

/// Parses RON text into a value tree, then finds each key's position in the text.
pub fn parse_ron(text: &str) -> Result<SValue, SyntaxError> {
    let opts =
        ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
    let mut v = opts
        .from_str::<PlainChild>(text)
        .map(PlainChild::into_svalue)
        .map_err(|e| SyntaxError {
            loc: Loc::new(e.span.start.line as u32, e.span.start.col as u32),
            message: e.code.to_string(),
        })?;
    let starts = line_starts(text);
    locate(text, &starts, &mut v, skip_trivia(text, 0));
    Ok(v)
}

/// The YAML parser's message without its `error: line L column C: ` prefix (the
/// diagnostic gives the position).
fn without_position(s: &str) -> &str {
    let t = s.strip_prefix("error: ").unwrap_or(s);
    match t.strip_prefix("line ").and_then(|r| r.split_once(": ")) {
        Some((pos, msg))
            if pos.split_once(" column ").is_some_and(|(l, c)| {
                l.bytes().all(|b| b.is_ascii_digit()) && c.bytes().all(|b| b.is_ascii_digit())
            }) =>
        {
            msg
        }
        _ => t,
    }
}

fn first_line(s: &str) -> String {
    s.lines().next().unwrap_or(s).to_string()
}

fn line_starts(text: &str) -> Vec<usize> {
    std::iter::once(0)
        .chain(text.match_indices('\n').map(|(i, _)| i + 1))
        .collect()
}

fn loc_of(text: &str, starts: &[usize], offset: usize) -> Loc {
    let line = starts.partition_point(|&s| s <= offset);
    let start = starts[line.saturating_sub(1)];
    let col = text[start..offset.min(text.len())].chars().count() + 1;
    Loc::new(line as u32, col as u32)
}

/// Skips white space and `//` or `/* */` comments.
fn skip_trivia(text: &str, mut i: usize) -> usize {
    let b = text.as_bytes();
    loop {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        match skip_comment(text, i) {
            Some(k) => i = k,
            None => return i.min(b.len()),
        }
    }
}

/// The offset just past the RON value that starts at `i` (brackets and strings balanced,
/// comments skipped); never past the end of `text`.
fn skip_value(text: &str, i: usize) -> usize {
    let b = text.as_bytes();
    let mut depth = 0usize;
    let mut j = i;
    while j < b.len() {
        if let Some(k) = skip_comment(text, j) {
            j = k;
            continue;
        }
        match b[j] {
            b'"' => j = skip_string(b, j),
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' => {
                if depth == 0 {
                    return j;
                }
                depth -= 1;
                if depth == 0 {
                    return j + 1;
                }
            }
            b',' if depth == 0 => return j,
            _ => {}
        }
        j += 1;
    }
    b.len()
}

/// The offset just past a `//` or `/* */` comment starting at `j`, if one does.
fn skip_comment(text: &str, j: usize) -> Option<usize> {
    let rest = text.get(j..)?;
    if rest.starts_with("//") {
        Some(rest.find('\n').map_or(text.len(), |n| j + n))
    } else {
        let body = rest.strip_prefix("/*")?;
        Some(body.find("*/").map_or(text.len(), |n| j + n + 4))
    }
}

/// The offset of the closing quote of the string whose opening quote is at `j` (the end
/// of the text if it is never closed).
fn skip_string(b: &[u8], mut j: usize) -> usize {
    j += 1;
    while j < b.len() && b[j] != b'"' {
        j += if b[j] == b'\\' { 2 } else { 1 };
    }
    j.min(b.len())
}

/// Sets the location of `v` (which starts at `at`) and of everything inside it.
fn locate(text: &str, starts: &[usize], v: &mut SValue, at: usize) {
    v.loc = loc_of(text, starts, at);
    let end = skip_value(text, at);
    match &mut v.kind {
        SKind::Seq(items) => {
            // Skip `[` (or a RON tuple's `(`), then each item and its comma.
            let mut i = text
                .get(at..end)
                .and_then(|r| r.find(['[', '(']))
                .map_or(at, |n| at + n + 1);
            for item in items {
                i = skip_trivia(text, i);
                locate(text, starts, item, i);
                i = skip_value(text, i);
                i = skip_trivia(text, i);
                if text.get(i..).is_some_and(|r| r.starts_with(',')) {
                    i += 1;
                }
            }
        }
        SKind::Map(entries) => {
            let region = text.get(at..end).unwrap_or_default();
            for e in entries {
                if let Some(k) = find_key(region, &e.key) {
                    e.loc = loc_of(text, starts, at + k);
                    let colon = text[at + k..].find(':').map_or(at + k, |n| at + k + n + 1);
                    locate(text, starts, &mut e.value, skip_trivia(text, colon));
                }
            }
        }
        SKind::Null => {
            // `Some(x)` unwrapped to x, or a real `None`: nothing inside to place.
        }
        _ => {}
    }
}

/// The offset of `key` used as a key (`key:` or `"key":`) in `region`, at nesting depth 1.
fn find_key(region: &str, key: &str) -> Option<usize> {
    let b = region.as_bytes();
    let mut depth = 0usize;
    let mut j = 0;
    while j < b.len() {
        if let Some(k) = skip_comment(region, j) {
            j = k;
            continue;
        }
        match b[j] {
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            b'"' => {
                let start = j;
                j = skip_string(b, j);
                if depth == 1
                    && region.get(start + 1..j) == Some(key)
                    && followed_by_colon(region, j + 1)
                {
                    return Some(start);
                }
            }
            c if depth == 1 && (c.is_ascii_alphabetic() || c == b'_') => {
                let start = j;
                while j < b.len() && (b[j].is_ascii_alphanumeric() || b[j] == b'_') {
                    j += 1;
                }
                if &region[start..j] == key && followed_by_colon(region, j) {
                    return Some(start);
                }
                continue;
            }
            _ => {}
        }
        j += 1;
    }
    None
}

fn followed_by_colon(region: &str, i: usize) -> bool {
    region
        .get(i..)
        .is_some_and(|r| r.trim_start().starts_with(':'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_keeps_positions_of_keys_and_values() {
        let v = parse_yaml("name: g\nnodes:\n  - id: a\n    params: {k: 3, r: 0.5}\n").unwrap();
        let nodes = &v.get("nodes").unwrap().value;
        let SKind::Seq(items) = &nodes.kind else {
            panic!()
        };
        let params = &items[0].get("params").unwrap().value;
        let r = params.get("r").unwrap();
        assert_eq!(r.loc, Loc::new(4, 20));
        assert_eq!(r.value.kind, SKind::Float(0.5));
        assert_eq!(items[0].get("id").unwrap().loc, Loc::new(3, 5));
    }

    #[test]
    fn yaml_errors_leave_the_position_to_the_diagnostic() {
        let e = parse_yaml("a: {b: 1\nc: 2\n").unwrap_err();
        assert!(
            e.loc.is_known() && !e.message.starts_with("error:"),
            "{}",
            e.message
        );
        assert_eq!(
            without_position("error: line 4 column 1: duplicate key"),
            "duplicate key"
        );
        assert_eq!(without_position("line one: x"), "line one: x");
    }

    #[test]
    fn yaml_11_booleans_stay_strings() {
        let v = parse_yaml("{id: y, in: n, on: yes, flag: true}").unwrap();
        assert_eq!(v.get("id").unwrap().value.kind, SKind::Str("y".into()));
        assert_eq!(v.get("on").unwrap().value.kind, SKind::Str("yes".into()));
        assert_eq!(v.get("flag").unwrap().value.kind, SKind::Bool(true));
    }

    #[test]
    fn yaml_syntax_error_has_position() {
        let e = parse_yaml("a: [1, 2\nb: 3\n").unwrap_err();
        assert!(e.loc.is_known(), "{e:?}");
    }

    #[test]
    fn ron_values_are_located_by_scanning() {
        let text = "(\n  name: \"g\",\n  nodes: [\n    (id: \"a\", params: {\"k\": 3}),\n    (id: \"b\"),\n  ],\n)\n";
        let v = parse_ron(text).unwrap();
        let SKind::Seq(items) = &v.get("nodes").unwrap().value.kind else {
            panic!()
        };
        assert_eq!(items.len(), 2);
        assert_eq!(items[1].get("id").unwrap().loc, Loc::new(5, 6));
        let k = items[0].get("params").unwrap().value.get("k").unwrap();
        assert_eq!(k.loc, Loc::new(4, 24));
        assert_eq!(k.value.kind, SKind::Int(3));
    }

    #[test]
    fn ron_syntax_error_has_position() {
        let e = parse_ron("(name: \"g\",\n nodes: [ (id: ) ])").unwrap_err();
        assert_eq!(e.loc.line, 2);
    }

    #[test]
    fn ron_comments_with_brackets_and_open_strings_are_scanned_past() {
        // Found by the graph mutation test: a `{` and a `"` inside a line comment made the
        // scanner run past the end of the text.
        let text = "(\n//{ The engi   engine-ron\",\n    seed: 7,\n    nodes: [\n        (id: \"a\", plugin: \"test.count\"),\n    ],\n)";
        let v = parse_ron(text).unwrap();
        let seed = v.get("seed").unwrap();
        assert_eq!((seed.loc.line, seed.value.loc.line), (3, 3));
        let nodes = v.get("nodes").unwrap();
        assert_eq!(nodes.loc.line, 4);
        // A backslash as the last character of an unterminated string.
        assert!(parse_ron("(a: \"x\\").is_err());
        assert_eq!(skip_value("\"ab\\", 0), 4);
        assert_eq!(skip_value("(/* ) */ 1), 2", 0), 11);
    }
}
