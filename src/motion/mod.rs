//! Human motion data: CMU ASF/AMC parsing, human forward kinematics, motion-set
//! manifests and fetching them with pinned checksums.

pub mod amc;
pub mod asf;
pub mod features;
pub mod fetch;
pub mod manifest;
pub mod retarget;
pub mod skeleton;

use std::fmt;

/// A parse error in a text file, with the 1-based line it was found on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParseError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: {}", self.file, self.line, self.message)
    }
}

impl std::error::Error for ParseError {}

/// Lines without comments and line endings (CRLF or LF), numbered from 1; blank lines
/// are dropped.
pub(crate) fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then_some((i + 1, l))
    })
}

/// Where a line-oriented parser is: the file and the current 1-based line, so that every
/// error names them. Parsers set `line` before reading each line; after the last one it
/// is the file's last content line (what end-of-file errors name).
struct Cursor<'a> {
    file: &'a str,
    line: usize,
}

impl<'a> Cursor<'a> {
    fn new(file: &'a str) -> Cursor<'a> {
        Cursor { file, line: 0 }
    }

    /// An error on the current line.
    fn err(&self, message: impl Into<String>) -> ParseError {
        self.err_at(self.line, message)
    }

    /// An error on another line (a block's first line, a line read earlier).
    fn err_at(&self, line: usize, message: impl Into<String>) -> ParseError {
        ParseError {
            file: self.file.to_string(),
            line,
            message: message.into(),
        }
    }

    /// An error on the last line, or line 1 for a file without content.
    fn err_at_end(&self, message: impl Into<String>) -> ParseError {
        self.err_at(self.line.max(1), message)
    }

    /// A finite number; `what` names the field in the message.
    fn num(&self, tok: &str, what: &str) -> Result<f64, ParseError> {
        tok.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.err(format!("{what}: `{tok}` is not a number")))
    }

    /// The first `N` tokens as finite numbers (more are ignored).
    fn nums<const N: usize>(&self, toks: &[&str], what: &str) -> Result<[f64; N], ParseError> {
        if toks.len() < N {
            return Err(self.err(format!(
                "{what}: expected {N} numbers, found {}",
                toks.len()
            )));
        }
        let mut out = [0.0; N];
        for (i, t) in toks.iter().take(N).enumerate() {
            out[i] = self.num(t, what)?;
        }
        Ok(out)
    }
}
