//! Diagnostics for pipeline files: every error names the file, line, column and key path,
//! and shows the offending line with a caret, so a user never has to guess where to look.

use std::fmt;
use std::ops::Range;

/// Where a value came from: a source (pipeline file or `--set` argument) and a byte span.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Origin {
    pub source: usize,
    pub span: Range<usize>,
}

/// The texts that configuration values were read from, kept so errors can quote them.
#[derive(Clone, Debug, Default)]
pub struct Sources {
    files: Vec<Source>,
}

#[derive(Clone, Debug)]
struct Source {
    name: String,
    text: String,
}

/// A resolved position, 1-based like editors show it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub line_text: String,
    pub width: usize,
}

impl Sources {
    pub fn add(&mut self, name: impl Into<String>, text: impl Into<String>) -> usize {
        self.files.push(Source {
            name: name.into(),
            text: text.into(),
        });
        self.files.len() - 1
    }

    pub fn name(&self, source: usize) -> &str {
        self.files.get(source).map_or("<unknown>", |s| &s.name)
    }

    pub fn locate(&self, origin: &Origin) -> Location {
        let Some(src) = self.files.get(origin.source) else {
            return Location {
                file: "<unknown>".into(),
                line: 0,
                column: 0,
                line_text: String::new(),
                width: 0,
            };
        };
        let text = &src.text;
        let start = clamp_to_char(text, origin.span.start.min(text.len()));
        let end = clamp_to_char(text, origin.span.end.clamp(start, text.len()));
        let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
        let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
        let line = text[..start].matches('\n').count() + 1;
        let column = text[line_start..start].chars().count() + 1;
        let line_text = text[line_start..line_end]
            .trim_end_matches('\r')
            .to_string();
        let width = text[start..end.min(line_end)].chars().count().max(1);
        Location {
            file: src.name.clone(),
            line,
            column,
            line_text,
            width,
        }
    }
}

fn clamp_to_char(text: &str, mut i: usize) -> usize {
    while i > 0 && !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// One configuration error, already resolved to a location so it can outlive the sources.
#[derive(Clone, Debug)]
pub struct Diagnostic {
    pub message: String,
    pub key: Option<String>,
    pub location: Option<Box<Location>>,
    pub notes: Vec<String>,
}

impl Diagnostic {
    pub fn new(message: impl Into<String>) -> Self {
        Diagnostic {
            message: message.into(),
            key: None,
            location: None,
            notes: Vec::new(),
        }
    }

    pub fn at(sources: &Sources, origin: &Origin, key: &str, message: impl Into<String>) -> Self {
        Diagnostic {
            message: message.into(),
            key: (!key.is_empty()).then(|| key.to_string()),
            location: Some(Box::new(sources.locate(origin))),
            notes: Vec::new(),
        }
    }

    pub fn note(mut self, note: impl Into<String>) -> Self {
        self.notes.push(note.into());
        self
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(loc) = &self.location {
            write!(f, "{}:{}:{}: ", loc.file, loc.line, loc.column)?;
        }
        if let Some(key) = &self.key {
            write!(f, "{key}: ")?;
        }
        write!(f, "{}", self.message)?;
        if let Some(loc) = &self.location
            && loc.line > 0
        {
            let num = loc.line.to_string();
            let pad = " ".repeat(num.len());
            write!(f, "\n{pad} |\n{num} | {}\n{pad} | ", loc.line_text)?;
            write!(
                f,
                "{}{}",
                " ".repeat(loc.column.saturating_sub(1)),
                "^".repeat(loc.width)
            )?;
        }
        for note in &self.notes {
            write!(f, "\n  = note: {note}")?;
        }
        Ok(())
    }
}

/// All the configuration errors found in one load; reported together.
#[derive(Clone, Debug)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "error: {d}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnostics {}

impl From<Diagnostic> for Diagnostics {
    fn from(d: Diagnostic) -> Self {
        Diagnostics(vec![d])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locates_line_and_column() {
        let mut s = Sources::default();
        let id = s.add("p.toml", "a = 1\r\nkind = \"plt\"\n");
        let loc = s.locate(&Origin {
            source: id,
            span: 14..19,
        });
        assert_eq!((loc.line, loc.column, loc.width), (2, 8, 5));
        assert_eq!(loc.line_text, "kind = \"plt\"");
    }
}
