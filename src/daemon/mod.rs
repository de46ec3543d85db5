//! STUB: daemon (replaced by its owner).
