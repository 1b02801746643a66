//! Pictures and plots for people: grey-level slices with marks drawn on them ([`picture`]) and
//! line plots ([`plot`]). Reports read results; they never reach into a solver.

pub mod overview;
pub mod picture;
pub mod plot;
