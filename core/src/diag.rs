//! Diagnostics: errors that point at a file, line and column, collected into one report.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A 1-based line and column in a source text; `0:0` when unknown.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Loc {
    /// 1-based line, 0 when unknown.
    pub line: u32,
    /// 1-based column, 0 when unknown.
    pub col: u32,
}

impl Loc {
    /// A known location.
    pub fn new(line: u32, col: u32) -> Loc {
        Loc { line, col }
    }

    /// True when the location points into the text.
    pub fn is_known(&self) -> bool {
        self.line > 0
    }
}

/// A text that diagnostics point into: a graph file, or the command line.
#[derive(Debug)]
pub struct SourceText {
    /// Path as the user gave it (or `<command line>`).
    pub path: PathBuf,
    /// The whole text.
    pub text: String,
}

impl SourceText {
    /// A named text.
    pub fn new(path: impl AsRef<Path>, text: impl Into<String>) -> Arc<SourceText> {
        Arc::new(SourceText {
            path: path.as_ref().to_path_buf(),
            text: text.into(),
        })
    }

    /// The text of a 1-based line, if it exists.
    pub fn line(&self, line: u32) -> Option<&str> {
        if line == 0 {
            return None;
        }
        self.text.lines().nth(line as usize - 1)
    }
}

/// One problem found in a graph or on the command line.
#[derive(Clone, Debug)]
pub struct Diagnostic {
    /// The text the problem is in.
    pub source: Arc<SourceText>,
    /// Where in it.
    pub loc: Loc,
    /// The node id concerned, if any.
    pub node: Option<String>,
    /// The node's plugin, if known.
    pub plugin: Option<String>,
    /// The field (parameter, key or port) concerned, if any.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
    /// What would fix it, if we know.
    pub help: Option<String>,
}

impl Diagnostic {
    /// A diagnostic at `loc` of `source`.
    pub fn new(source: &Arc<SourceText>, loc: Loc, message: impl Into<String>) -> Diagnostic {
        Diagnostic {
            source: source.clone(),
            loc,
            node: None,
            plugin: None,
            field: None,
            message: message.into(),
            help: None,
        }
    }

    /// Names the node (and its plugin) the problem belongs to.
    pub fn node(mut self, id: &str, plugin: Option<&str>) -> Self {
        self.node = Some(id.to_string());
        self.plugin = plugin.map(str::to_string);
        self
    }

    /// Names the field the problem is in.
    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// Adds a hint.
    pub fn help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "error: {}", self.source.path.display())?;
        if self.loc.is_known() {
            write!(f, ":{}:{}", self.loc.line, self.loc.col)?;
        }
        write!(f, ": ")?;
        if let Some(node) = &self.node {
            match &self.plugin {
                Some(p) => write!(f, "node `{node}` ({p}): ")?,
                None => write!(f, "node `{node}`: ")?,
            }
        }
        if let Some(field) = &self.field {
            write!(f, "field `{field}`: ")?;
        }
        write!(f, "{}", self.message)?;
        if let Some(line) = self.source.line(self.loc.line) {
            let (line, col) = snippet(line, self.loc.col as usize);
            let num = self.loc.line.to_string();
            let pad = " ".repeat(num.len());
            let caret = " ".repeat(col.saturating_sub(1));
            write!(f, "\n {pad} |\n {num} | {line}\n {pad} | {caret}^")?;
        }
        if let Some(help) = &self.help {
            write!(f, "\n  = help: {help}")?;
        }
        Ok(())
    }
}

/// Characters of a source line shown under a diagnostic.
const SNIPPET: usize = 120;

/// A line cut to [`SNIPPET`] characters around 1-based `col` (`…` marks a cut), and the
/// column in what is shown.
fn snippet(line: &str, col: usize) -> (String, usize) {
    let chars: Vec<char> = line.chars().collect();
    if chars.len() <= SNIPPET {
        return (line.to_string(), col);
    }
    let start = col.saturating_sub(SNIPPET / 2).min(chars.len() - SNIPPET);
    let end = start + SNIPPET;
    let mut shown: String = if start > 0 {
        "…".into()
    } else {
        String::new()
    };
    shown.extend(&chars[start..end]);
    if end < chars.len() {
        shown.push('…');
    }
    (shown, col - start + usize::from(start > 0))
}

/// All problems found in one check, in source order.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// The problems.
    pub diagnostics: Vec<Diagnostic>,
}

impl Report {
    /// Adds a problem.
    pub fn push(&mut self, d: Diagnostic) {
        self.diagnostics.push(d);
    }

    /// True when no problem was found.
    pub fn is_empty(&self) -> bool {
        self.diagnostics.is_empty()
    }

    /// Sorts the problems by file position, keeping the order of equal positions.
    pub fn sort(&mut self) {
        self.diagnostics.sort_by_key(|d| d.loc);
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for d in &self.diagnostics {
            writeln!(f, "{d}\n")?;
        }
        let n = self.diagnostics.len();
        write!(f, "{n} error{} found", if n == 1 { "" } else { "s" })
    }
}

impl std::error::Error for Report {}

/// The closest candidate to `word` by edit distance, if it is close enough to be a typo.
pub fn did_you_mean<'a>(
    word: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<&'a str> {
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        let d = edit_distance(&word.to_lowercase(), &c.to_lowercase());
        let limit = (c.chars().count().max(word.chars().count()) / 2).max(2);
        let prefix = word
            .chars()
            .zip(c.chars())
            .take_while(|(x, y)| x == y)
            .count()
            >= 3;
        if (d <= limit || prefix) && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, c));
        }
    }
    best.map(|(_, c)| c)
}

/// Levenshtein distance between two strings, by characters.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_find_typos_not_strangers() {
        let names = ["eps_m", "min_points", "border"];
        assert_eq!(did_you_mean("epsilon", names), Some("eps_m"));
        assert_eq!(did_you_mean("min_pts", names), Some("min_points"));
        assert_eq!(did_you_mean("colour", names), None);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }

    #[test]
    fn long_lines_are_cut_around_the_column() {
        let line = format!("{}X{}", "a".repeat(500), "b".repeat(500));
        let (shown, col) = snippet(&line, 501);
        assert_eq!(shown.chars().nth(col - 1), Some('X'));
        assert!(shown.starts_with('…') && shown.ends_with('…'), "{shown}");
        assert!(shown.chars().count() <= SNIPPET + 2);
        assert_eq!(snippet("short", 3), ("short".to_string(), 3));
        let (shown, col) = snippet(&line, 2);
        assert_eq!(
            (shown.chars().nth(col - 1), shown.starts_with('a')),
            (Some('a'), true)
        );
    }

    #[test]
    fn display_shows_location_node_field_and_caret() {
        let src = SourceText::new("g.yaml", "a: 1\nnodes:\n  - {id: x, plugin: y}\n");
        let d = Diagnostic::new(&src, Loc::new(3, 17), "unknown plugin `y`")
            .node("x", None)
            .field("plugin")
            .help("did you mean `z`?");
        let s = d.to_string();
        assert!(
            s.starts_with("error: g.yaml:3:17: node `x`: field `plugin`: unknown plugin `y`"),
            "{s}"
        );
        assert!(s.contains("3 |   - {id: x, plugin: y}"), "{s}");
        assert!(s.contains(&format!("| {}^", " ".repeat(16))), "{s}");
    }
}
