//! SIMD row kernels (x86_64 AVX2), chosen at runtime; bit-exact with the scalar kernels of
//! [`super::kernels`].

use super::kernels::Kernels;

/// Every SIMD kernel set this CPU supports.
pub fn available() -> Vec<Kernels> {
    Vec::new()
}

/// The fastest SIMD kernel set, if any.
pub fn best() -> Option<Kernels> {
    None
}
