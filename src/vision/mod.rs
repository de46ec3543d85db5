//! STUB: vision (replaced by its owner).

/// A model file could not be used.
#[derive(Debug, thiserror::Error)]
#[error("model error")]
pub struct ModelError;

pub mod features;
pub mod classifier;
pub mod postfilter;
pub mod operating_point;
