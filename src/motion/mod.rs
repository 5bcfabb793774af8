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
