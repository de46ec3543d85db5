//! STUB: vision (replaced by its owner).

/// A model file could not be used.
#[derive(Debug, thiserror::Error)]
#[error("model error")]
pub struct ModelError;
