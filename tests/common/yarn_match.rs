//! Found cell yarns against the generator's truth, for the segmentation tests: the centreline
//! distance and a one-to-one matching of yarns of the same kind.

use nalgebra::Point3;
use weavemap::lattice::Lattice;
use weavemap::segment::yarn_model::YarnModel;
use weavemap::synth::CellYarn;

/// RMS over one period of the truth of the distance to the nearest lattice image of `y`.
pub fn rms_to_truth(lattice: &Lattice, truth: &CellYarn, y: &YarnModel) -> f64 {
    let n = 4 * y.samples_per_voxel();
    let dense: Vec<Point3<f64>> = (0..3 * n).map(|k| y.point(k as f64 / n as f64 - 1.0)).collect();
    truth.rms_distance_to(lattice, &dense, 200)
}

/// Matches each item of `from`, in order, to the nearest by `distance` of the items of `to` that
/// `compatible` accepts and no earlier item took: per item of `from`, its index in `to` and the
/// distance. Panics when an item finds no candidate left.
pub fn match_nearest<A, B>(
    from: &[A],
    to: &[B],
    compatible: impl Fn(&A, &B) -> bool,
    distance: impl Fn(&A, &B) -> f64,
) -> Vec<(usize, f64)> {
    let mut used = vec![false; to.len()];
    from.iter()
        .map(|a| {
            let (j, d) = to
                .iter()
                .enumerate()
                .filter(|(j, b)| !used[*j] && compatible(a, b))
                .map(|(j, b)| (j, distance(a, b)))
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .expect("an unmatched candidate of the same kind");
            used[j] = true;
            (j, d)
        })
        .collect()
}
