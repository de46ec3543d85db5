//! STUB: geometry (replaced by its owner).
