//! STUB: config (replaced by its owner).

/// A config file could not be used.
#[derive(Debug, thiserror::Error)]
#[error("config error")]
pub struct ConfigError;
