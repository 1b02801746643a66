//! The checks a lattice passes before a stage works on it: whatever a person or a file gives
//! (`lattice.json`, the `lattice` block of `cell.json`, the lattice of `cell_yarns.json`) is
//! refused at once, in constant time, when a stage could not use it or would work without end on
//! it.
//!
//! With `T` the matrix whose rows are a1, a2, a3:
//!
//! - every number finite;
//! - right-handed, `det T > 0` (`weavemap lattice` writes right-handed bases; a left-handed one
//!   mirrors the cell's coordinates);
//! - far from dependent: the normalised volume `|det T| / (|a1||a2||a3|)` (1 for an orthogonal
//!   basis, the product of the sines of the cell's angles) at least [`MIN_NORMALISED_VOLUME`];
//! - the basis heights `h_i = |det T| / |a_j × a_k|` (the distance between neighbouring lattice
//!   planes spanned by the other two vectors) at least [`MIN_BASIS_HEIGHT`] voxels;
//! - when the region is known, each height at most the region's extent along that planes' unit
//!   normal `n_i = (a_j × a_k) / |a_j × a_k|`: `Σ_axis N_axis |n_i[axis]|` voxels for a region of
//!   `N_x × N_y × N_z` voxels. A cell taller than that lies whole nowhere in the region.

use nalgebra::Vector3;

use super::Lattice;
use crate::error::{Error, Result};

/// Smallest normalised volume `|det T| / (|a1||a2||a3|)` of a usable lattice.
///
/// A reduced basis (what `weavemap lattice` writes) has every angle between 60° and 120°, so its
/// normalised volume is at least `sin³ 60° ≈ 0.65` and about 0.9 for the weaves seen so far. 0.05
/// is an order of magnitude below that: only a basis with two vectors within about 3° of each
/// other, or a third within about 3° of the plane of the others, is refused. Such a basis
/// describes a sliver of a cell that the cell stage would tile without end.
pub const MIN_NORMALISED_VOLUME: f64 = 0.05;

/// Smallest basis height (distance between neighbouring lattice planes), voxels.
///
/// A cell thinner than two voxels between two of its faces has fewer samples across than the
/// interpolation needs to tell a yarn from the matrix; no weave scanned at a usable resolution
/// repeats that finely.
pub const MIN_BASIS_HEIGHT: f64 = 2.0;

const NAMES: [&str; 3] = ["a1", "a2", "a3"];

impl Lattice {
    /// The basis heights `h_i = |det T| / |a_j × a_k|`: the distance between neighbouring lattice
    /// planes spanned by the two vectors other than `a_i`, voxels.
    pub fn basis_heights(&self) -> [f64; 3] {
        let det = self.t().determinant().abs();
        [0, 1, 2].map(|i| det / self.a((i + 1) % 3).cross(&self.a((i + 2) % 3)).norm())
    }

    /// The normalised volume `|det T| / (|a1||a2||a3|)`: 1 for an orthogonal basis, 0 for a
    /// dependent one.
    pub fn normalised_volume(&self) -> f64 {
        let norms: f64 = (0..3).map(|i| self.a(i).norm()).product();
        self.t().determinant().abs() / norms
    }

    /// Checks the lattice as described in [`crate::lattice::validate`]; `region_shape_xyz`, when
    /// known, is the region's size in voxels `[N_x, N_y, N_z]` the lattice is used in. The error
    /// says what is wrong and by how much; the caller adds the file it came from.
    pub fn validate(&self, region_shape_xyz: Option<[usize; 3]>) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(m));
        if !self.vectors.iter().chain(std::iter::once(&self.origin)).flatten().all(|v| v.is_finite()) {
            return bad(format!(
                "lattice vectors {:?} and origin {:?} must be finite numbers",
                self.vectors, self.origin
            ));
        }
        let norms = [0, 1, 2].map(|i| self.a(i).norm());
        if let Some(i) = (0..3).find(|&i| norms[i] < MIN_BASIS_HEIGHT) {
            return bad(format!(
                "lattice vector {} = {:?} is {:.3} voxels long, less than the {MIN_BASIS_HEIGHT} voxels a cell needs",
                NAMES[i], self.vectors[i], norms[i]
            ));
        }
        let det = self.t().determinant();
        let volume = det.abs() / norms.iter().product::<f64>();
        if volume < MIN_NORMALISED_VOLUME {
            // The pair at the smallest angle; the normalised volume is at most the sine of each
            // pair's angle, so a small sine explains it.
            let (i, j, sine) = [(0, 1), (0, 2), (1, 2)]
                .map(|(i, j)| (i, j, self.a(i).cross(&self.a(j)).norm() / (norms[i] * norms[j])))
                .into_iter()
                .fold((0, 1, f64::INFINITY), |best, c| if c.2 < best.2 { c } else { best });
            let what = if sine < 2.0 * MIN_NORMALISED_VOLUME {
                format!("lattice vectors {} and {} are nearly parallel", NAMES[i], NAMES[j])
            } else {
                "lattice vectors a1, a2 and a3 are nearly coplanar".to_string()
            };
            return bad(format!(
                "{what} (normalised volume |det T| / (|a1||a2||a3|) = {volume:.4}; at least {MIN_NORMALISED_VOLUME} \
                 needed): a nearly dependent basis {:?} makes a sliver of a cell; `weavemap lattice` writes a reduced \
                 basis",
                self.vectors
            ));
        }
        if det < 0.0 {
            return bad(format!(
                "lattice vectors {:?} are left-handed (det T = {det:.1} < 0): swap two of them or negate one",
                self.vectors
            ));
        }
        let heights = self.basis_heights();
        if let Some(i) = (0..3).find(|&i| heights[i] < MIN_BASIS_HEIGHT) {
            return bad(format!(
                "the cell is {:.3} voxels thick along {} (between the planes of {} and {}), less than the \
                 {MIN_BASIS_HEIGHT} voxels a cell needs",
                heights[i],
                NAMES[i],
                NAMES[(i + 1) % 3],
                NAMES[(i + 2) % 3]
            ));
        }
        if let Some(shape) = region_shape_xyz {
            let n_of = Vector3::from(shape.map(|n| n as f64));
            for (i, &h) in heights.iter().enumerate() {
                let normal = self.a((i + 1) % 3).cross(&self.a((i + 2) % 3)).normalize();
                let extent = normal.abs().dot(&n_of);
                if h > extent {
                    return bad(format!(
                        "the cell does not fit in the region: it is {h:.1} voxels thick along {} (between the planes \
                         of {} and {}) but the region of {}x{}x{} voxels spans {extent:.1} voxels along that normal",
                        NAMES[i],
                        NAMES[(i + 1) % 3],
                        NAMES[(i + 2) % 3],
                        shape[0],
                        shape[1],
                        shape[2]
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(vectors: [[f64; 3]; 3]) -> Lattice {
        Lattice { vectors, origin: [0.0; 3] }
    }

    fn message(l: &Lattice, region: Option<[usize; 3]>) -> String {
        l.validate(region).expect_err("the lattice should be refused").to_string()
    }

    /// A sheared weave-like basis, right-handed, normalised volume about 0.9.
    const GOOD: [[f64; 3]; 3] = [[44.8, 0.05, 17.7], [-0.97, 20.1, 0.95], [-21.0, 1.1, 37.8]];

    #[test]
    fn heights_and_normalised_volume_of_an_orthogonal_box() {
        let l = lattice([[10.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 7.0]]);
        assert_eq!(l.basis_heights(), [10.0, 4.0, 7.0]);
        assert!((l.normalised_volume() - 1.0).abs() < 1e-15);
        // A shear along x keeps the heights normal to y and z and the volume.
        let s = lattice([[10.0, 0.0, 0.0], [3.0, 4.0, 0.0], [-2.0, 0.0, 7.0]]);
        let h = s.basis_heights();
        assert!((h[1] - 4.0).abs() < 1e-12 && (h[2] - 7.0).abs() < 1e-12, "{h:?}");
        // a2 × a3 = (28, −21, 8): h1 = det T / |a2 × a3| = 280 / √1289.
        assert!((h[0] - 280.0 / 1289f64.sqrt()).abs() < 1e-12, "{h:?}");
        assert!((s.normalised_volume() - 280.0 / (10.0 * 5.0 * 53f64.sqrt())).abs() < 1e-12);
    }

    #[test]
    fn a_weave_basis_is_accepted_in_a_region_that_holds_it() {
        let l = lattice(GOOD);
        assert!(l.normalised_volume() > 0.85);
        l.validate(None).unwrap();
        l.validate(Some([160, 80, 160])).unwrap();
    }

    #[test]
    fn a_third_vector_near_the_first_is_refused_naming_the_pair() {
        // a3 → a1 + 0.01 a3: normalised volume about 0.008.
        let mut v = GOOD;
        v[2] = [0, 1, 2].map(|k| GOOD[0][k] + 0.01 * GOOD[2][k]);
        let l = lattice(v);
        assert!(l.normalised_volume() < 0.01);
        let m = message(&l, None);
        assert!(m.contains("a1 and a3 are nearly parallel") && m.contains("at least 0.05"), "{m}");
    }

    #[test]
    fn coplanar_vectors_at_wide_angles_are_refused_as_coplanar() {
        // a3 at 1.1° above the plane of a1 and a2, 45° from each: normalised volume 0.02.
        let l = lattice([[40.0, 0.0, 0.0], [0.0, 40.0, 0.0], [28.0, 28.0, 0.8]]);
        let m = message(&l, None);
        assert!(m.contains("nearly coplanar"), "{m}");
        // Just above the bound is accepted.
        let ok = lattice([[40.0, 0.0, 0.0], [0.0, 40.0, 0.0], [28.0, 28.0, 2.4]]);
        assert!(ok.normalised_volume() > MIN_NORMALISED_VOLUME, "{}", ok.normalised_volume());
        ok.validate(None).unwrap();
    }

    #[test]
    fn a_left_handed_basis_is_refused_and_its_mirror_accepted() {
        let mut v = GOOD;
        v[1] = v[1].map(|c| -c);
        assert!(message(&lattice(v), None).contains("left-handed"));
        v.swap(0, 2);
        lattice(v).validate(None).unwrap();
    }

    #[test]
    fn a_thin_cell_is_refused_by_its_height_even_with_long_vectors() {
        // Vectors of 10+ voxels but lattice planes of a2 and a3 1.5 voxels apart along x.
        let l = lattice([[1.5, 0.0, 10.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]]);
        assert!(l.normalised_volume() > 0.1);
        let m = message(&l, None);
        assert!(m.contains("1.500 voxels thick along a1"), "{m}");
        let short = lattice([[1.5, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]]);
        assert!(message(&short, None).contains("a1 = [1.5, 0.0, 0.0] is 1.500 voxels long"));
    }

    #[test]
    fn a_cell_taller_than_the_region_along_its_normal_is_refused() {
        let l = lattice([[20.0, 0.0, 0.0], [0.0, 10.0, 0.0], [5.0, 0.0, 30.0]]);
        l.validate(Some([20, 10, 30])).unwrap();
        let m = message(&l, Some([40, 40, 29]));
        assert!(m.contains("does not fit") && m.contains("30.0 voxels thick along a3"), "{m}");
        // An oblique a1: the planes of a2 and a3 are normal to x, 20 voxels apart however long a1 is.
        let o = lattice([[20.0, 0.0, 20.0], [0.0, 10.0, 0.0], [0.0, 0.0, 30.0]]);
        assert!(message(&o, Some([19, 100, 100])).contains("thick along a1"));
        o.validate(Some([20, 100, 100])).unwrap();
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let mut v = GOOD;
        v[1][2] = f64::NAN;
        assert!(message(&lattice(v), None).contains("finite"));
        let l = Lattice { vectors: GOOD, origin: [0.0, f64::INFINITY, 0.0] };
        assert!(message(&l, None).contains("finite"));
    }
}
