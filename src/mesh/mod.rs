//! The structured tetrahedral mesh of the registration and its P1 fields.
//!
//! A box of voxel space is cut into a grid of hexahedra, each split into six tetrahedra along
//! its main diagonal ([`structured_tet_mesh`]); fields live on the nodes and are interpolated
//! linearly inside each tetrahedron ([`tet4`]); any point is located in constant time
//! ([`locate`]); [`quality`] gives the usual shape figures and [`vtu`] writes the mesh with its
//! fields for ParaView and [`vtu_read`] reads it back for the transport stage.

pub mod locate;
pub mod quality;
pub mod structured_tet_mesh;
pub mod tet4;
pub mod vtu;
pub mod vtu_read;

pub use locate::Location;
pub use structured_tet_mesh::{StructuredTetMesh, HEX_CORNERS, KUHN_TETS};
