//! weavemap: the yarn architecture of a 3D woven composite from its X-ray CT volume.
//!
//! The modules follow the pipeline, and data flows one way through them:
//!
//! ```text
//! volume ─▶ lattice ─▶ cell ─▶ segment ─┐
//!    │                                  ├─▶ transport ─▶ export
//!    └──────▶ mesh ─▶ dvc ──────────────┘
//! synth (pseudo-CT with ground truth) and report (pictures, plots) stand beside it.
//! ```
//!
//! Conventions, fixed for every module:
//! - a volume is stored z-major, array index `[z][y][x]`, x fastest; a TIFF page is a z slice;
//! - voxel `(i, j, k)` (x, y, z indices) has its centre at `(x, y, z) = (i, j, k)`, in voxel units;
//! - lattice vectors are given in (x, y, z) voxel units.

pub mod atomic;
pub mod error;
pub mod fft;
pub mod progress;
pub mod yarns;

pub mod cell;
pub mod dvc;
pub mod export;
pub mod interp;
pub mod lattice;
pub mod mesh;
pub mod report;
pub mod segment;
pub mod synth;
pub mod transport;
pub mod validate;
pub mod volume;
pub mod weave;
pub mod yarn_section;

pub use error::{Error, Result};
