//! Inputs are never overwritten: every file a volume is read from is remembered (canonical path)
//! for the life of the process, and writing onto one of them is refused.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::error::{Error, Result};

static INPUTS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Remembers `paths` as inputs.
pub(super) fn remember_inputs(paths: &[PathBuf]) {
    let mut inputs = INPUTS.lock().unwrap_or_else(|p| p.into_inner());
    for p in paths {
        if let Ok(c) = p.canonicalize() {
            if !inputs.contains(&c) {
                inputs.push(c);
            }
        }
    }
}

/// True when `path` names a file a volume was read from.
pub(super) fn is_input(path: &Path) -> bool {
    match path.canonicalize() {
        Ok(c) => INPUTS.lock().unwrap_or_else(|p| p.into_inner()).contains(&c),
        Err(_) => false,
    }
}

/// An error if any of `outputs` is a file a volume was read from.
pub(super) fn check_not_input(outputs: &[PathBuf]) -> Result<()> {
    for out in outputs {
        if is_input(out) {
            return Err(Error::InvalidInput(format!(
                "{}: refusing to overwrite a file a volume was read from; write to another path",
                out.display()
            )));
        }
    }
    Ok(())
}
