//! Global finite-element digital volume correlation of the ideal volume onto the real one
//! (paper section 5).

// Index loops mirror the formulas (nodes a, b; components i, j) and are kept as such.
#![allow(clippy::needless_range_loop)]

pub mod assemble;
pub mod block;
pub mod block_source;
pub mod cell_source;
pub mod conjugate_gradient;
pub mod cubic_sampler;
pub mod earlier_stage_factor;
pub mod equilibrium_gap;
pub mod functional;
pub mod gauss_newton;
pub mod gaussian_prefilter;
pub mod halo_prefilter;
pub mod image_pyramid;
pub mod laplacian;
pub mod matrix_kernel;
pub mod nested_dissection;
pub mod node_block_jacobi;
pub mod outputs;
pub mod periodic_reference;
pub mod phase_mask;
pub mod reference_gradient;
pub mod region_images;
pub mod rhs_kernel;
pub mod rigid_init;
pub mod schedule;
pub mod sparse_cholesky;
pub mod sparse_pattern;
pub mod spline_block_average;
pub mod stage_voxels;
pub mod tet_runs;
pub mod two_level;
pub mod voxel_set;

pub use block_source::{BlockSource, FileRealSource, InMemorySource};
pub use functional::DvcImages;
pub use region_images::RegionImages;
pub use rigid_init::rigid_translation;
pub use schedule::{
    register, register_source, register_with_progress, NodalFields, RegisterOptions, Registration, SolverChoice,
    DEFAULT_LENGTHS,
};
