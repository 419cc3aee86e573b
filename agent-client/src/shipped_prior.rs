//! The shipped survivor prior (`agent-client/models/prior.xfm`) and how a command names one.
//!
//! The file is embedded in the binaries, so every tool has the shipped prior without a path;
//! `--prior FILE` takes another, `--prior none` the uniform prior (calibration only).

use std::path::Path;
use std::sync::Arc;

use thiserror::Error;
use xface_protocol::picture::belief::{PriorError, PriorModel};

/// The shipped prior model file, as built (`xface-train prior`, see the README).
pub const SHIPPED_PRIOR: &[u8] = include_bytes!("../models/prior.xfm");

/// A prior that could not be loaded.
#[derive(Debug, Error)]
pub enum PriorLoadError {
    #[error("{file}: cannot read")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {source}")]
    Invalid {
        file: String,
        #[source]
        source: PriorError,
    },
}

/// The shipped prior.
pub fn shipped() -> Result<Arc<PriorModel>, PriorLoadError> {
    PriorModel::from_bytes(SHIPPED_PRIOR)
        .map(Arc::new)
        .map_err(|source| PriorLoadError::Invalid {
            file: "agent-client/models/prior.xfm (embedded)".into(),
            source,
        })
}

/// A prior model file.
pub fn load(path: &Path) -> Result<Arc<PriorModel>, PriorLoadError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| PriorLoadError::Io {
        file: file.clone(),
        source,
    })?;
    PriorModel::from_bytes(&bytes)
        .map(Arc::new)
        .map_err(|source| PriorLoadError::Invalid { file, source })
}

/// `none` (uniform), a file path, or absent (the shipped prior).
pub fn from_flag(flag: Option<&str>) -> Result<Arc<PriorModel>, PriorLoadError> {
    match flag {
        None => shipped(),
        Some("none") => Ok(Arc::new(PriorModel::default())),
        Some(path) => load(Path::new(path)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_prior_loads_and_fits_its_budget() {
        assert!(shipped().is_ok());
        assert!(SHIPPED_PRIOR.len() <= 16 * 1024);
        assert_eq!(*from_flag(Some("none")).unwrap(), PriorModel::default());
        assert!(matches!(
            from_flag(Some("/nonexistent/prior.xfm")),
            Err(PriorLoadError::Io { .. })
        ));
    }
}
