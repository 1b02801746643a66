//! Pictures and plots for people: grey-level slices with marks drawn on them ([`picture`]), line
//! plots ([`plot`]), slices in charts with axes and colour bars ([`slice_figure`]), and the
//! self-contained page of a finished run ([`run_report`]). Reports read results; they never reach
//! into a solver.

pub mod autocorrelation_planes;
pub mod base64;
pub mod colour_map;
pub mod html_page;
pub mod mesh_slice;
pub mod overview;
pub mod picture;
pub mod plot;
pub mod run_folder;
pub mod run_report;
pub mod slice_figure;
