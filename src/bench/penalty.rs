//! Placeholder for the penalty-stiffness report (`penalty.md` and its plot): the real module replaces this file on merge.
//! It has the same interface, so the driver already calls it, and it writes nothing yet.

use std::path::{Path, PathBuf};

/// What to run.
pub struct Options {
    pub quick: bool,
}

/// The files written and a Markdown section for index.md.
pub struct Summary {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// How many runs `write` will report to the progress bar.
pub fn runs(_opts: &Options) -> u64 {
    0
}

/// Writes nothing and returns an empty summary (see the module comment).
pub fn write(
    _out: &Path,
    _opts: &Options,
    _progress: &indicatif::ProgressBar,
) -> anyhow::Result<Summary> {
    Ok(Summary {
        files: Vec::new(),
        markdown: String::new(),
    })
}
