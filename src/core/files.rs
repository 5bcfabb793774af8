//! File writes whose errors name the file: a full disk, a file-size limit (`ulimit -f`,
//! EFBIG) or a permission problem otherwise reads as a bare OS message.

use std::path::Path;

use anyhow::{Context, Result};

/// `std::fs::write`, with the path in the error.
pub fn write(path: impl AsRef<Path>, contents: impl AsRef<[u8]>) -> Result<()> {
    let path = path.as_ref();
    std::fs::write(path, contents).with_context(|| format!("cannot write {}", path.display()))
}
