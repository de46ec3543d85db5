//! STUB: capture (replaced by its owner).
