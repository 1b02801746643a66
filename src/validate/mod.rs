//! Validation of a registration on the user's own scan: the scan is warped by a known smooth
//! displacement ũ of the amplitude the registration found, noise of the scan's own level is added,
//! the scan is registered onto the warped copy with the registration's settings, and the registered
//! `u` is compared with ũ.
//!
//! With the registration's convention `f(x) ≈ g(x + u(x))` (reference `f` = the scan, `g` = the
//! warped copy) the copy is
//!
//! ```text
//! g_w(y) = s(X(y)) + σ n(y),      X(y) + ũ(X(y)) = y,
//! ```
//!
//! `s` the scan's cubic B-spline, `X` the exact inverse of `x ↦ x + ũ(x)` and `n` unit white
//! noise, so that `g_w(x + ũ(x)) = s(x)` up to the noise and a registration without error returns
//! `u = ũ` at every node.
//!
//! - [`known_displacement`]: ũ, a sum of low-frequency sines with random directions and phases,
//!   scaled to an amplitude;
//! - [`noise_level`]: the scan's noise σ, estimated robustly from the volume itself;
//! - [`warp`]: the warped, noisy copy `g_w`;
//! - [`displacement_error`]: `u − ũ` at the mesh nodes away from the region's faces, its statistics
//!   and its magnitude on the mid slices; several known fields (seeds) pool their nodes, since one
//!   field of a few modes samples the registration's response to a displacement unevenly;
//! - [`error_map`]: the mid slices of `|u − ũ|` as a PNG figure.

pub mod displacement_error;
pub mod error_map;
pub mod known_displacement;
pub mod noise_level;
pub mod warp;

pub use displacement_error::{band_errors, nodal_error, ErrorStats, NodalError};
pub use known_displacement::{known_displacement, rms_about_mean};
pub use noise_level::{noise_sigma, NOISE_FORMULA};
pub use warp::warp_volume;
