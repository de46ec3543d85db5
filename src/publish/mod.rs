//! STUB: publish (replaced by its owner).
