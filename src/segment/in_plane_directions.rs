//! The two yarn families' directions as the two peaks of the local fibre orientations projected
//! onto the layer plane.
//!
//! A yarn's mean direction, its period vector over the cell, lies in the plane of the layers
//! (spanned by the lattice vectors a1 and a3; a2 is the stacking, nearest the thickness y): a
//! yarn does not advance through the thickness over a period. Its local orientation does leave
//! that plane, by the crimp angle, which in a plain weave reaches 25° or more and spends most of
//! the yarn's length near its extremes; clustering the 3D orientations then splits a family into
//! its up and down slopes and may merge the other's. Projected onto the layer plane, the crimp
//! drops out, and each family is one narrow peak of the in-plane angle.
//!
//! With `n = (a1 × a3)/|a1 × a3|`, `e_a = a1/|a1|`, `e_b = n × e_a`, each local orientation `v`
//! of weight `w` ([`super::structure_tensor::local_orientations`]) gives
//!
//! ```text
//! u = v − (v·n) n,     φ = atan2(u·e_b, u·e_a) mod π,     weight w |u|²
//! ```
//! (through-thickness orientations, binders crossing the layers, count little). The weighted
//! histogram of `φ` ([`BINS`] bins over 180°, smoothed by a periodic Gaussian of [`SMOOTH_DEG`])
//! has the families as its two highest peaks at least [`MIN_SEPARATION_DEG`] apart; each is
//! refined to the axial mean `½ atan2(Σ w sin 2φ, Σ w cos 2φ)` within [`REFINE_DEG`] of it. A peak
//! within [`SNAP_DEG`] of a short in-plane lattice vector `m₁a1 + m₃a3` (`|mᵢ| ≤ 2`, the shortest
//! of those within reach) is moved onto it: a yarn's period is a short lattice vector, and the
//! tracking along it closes exactly. (The peak of a family may sit a few degrees off its period:
//! 3.7° on the `hard` preset's wefts, whose period is 2a1 + a3, where the longer 3a1 + 2a3 is
//! 2.6° from the peak; hence the short vectors only, and a reach of 5°.) The peak nearer the
//! given warp direction names the warps.

use nalgebra::Vector3;
use ndarray::ArrayView3;

use super::structure_tensor::local_orientations;
use crate::cell::CellGrid;
use crate::error::{Error, Result};

/// Histogram bins over 180°.
pub const BINS: usize = 360;
/// σ of the periodic Gaussian smoothing the histogram, degrees.
pub const SMOOTH_DEG: f64 = 2.0;
/// Least angle between the two families' peaks, degrees.
pub const MIN_SEPARATION_DEG: f64 = 25.0;
/// Least height of the second family's peak over the first's: below it the second peak is the
/// histogram's rounding noise, not a family (the weakest family met, the angle interlock's
/// binders, peaks at 1 % of its wefts).
pub const MIN_PEAK_RATIO: f64 = 1e-3;
/// Half-width of the window of the axial mean around a peak, degrees.
pub const REFINE_DEG: f64 = 7.0;
/// Largest angle from a peak to the lattice vector it is moved onto, degrees.
pub const SNAP_DEG: f64 = 5.0;
/// Largest angle between a given direction and the estimate before `segment --directions given`
/// warns (or, with `--strict`, refuses), degrees: tracked along a direction θ off its mean, a
/// yarn drifts sideways by `|P| tan θ` over a period `|P|`; at 8° over a 30-voxel period that is
/// 4 voxels, about a yarn's half-width, where a slice-to-slice search starts to lose it.
pub const DIRECTION_TOLERANCE_DEG: f64 = 8.0;
/// Largest lattice coefficient of the vectors a peak may be moved onto.
const SNAP_MAX_COEFF: i32 = 2;

/// The families' in-plane directions.
#[derive(Debug, Clone, PartialEq)]
pub struct InPlaneDirections {
    /// Unit warp direction, (x, y, z), signed along the given warp direction.
    pub warp: [f64; 3],
    /// Unit weft direction, (x, y, z), signed along the given weft direction.
    pub weft: [f64; 3],
    /// The lattice vector (coefficients of a1, a2, a3) each was moved onto, if any.
    pub warp_lattice_vector: Option<[i32; 3]>,
    pub weft_lattice_vector: Option<[i32; 3]>,
    /// Height of the weaker peak over the stronger (smoothed histogram).
    pub peak_ratio: f64,
    /// Angle between the two directions, degrees.
    pub separation_deg: f64,
}

fn gcd(a: i32, b: i32) -> i32 {
    if b == 0 {
        a.abs()
    } else {
        gcd(b, a % b)
    }
}

/// The shortest lattice vector `m₁a1 + m₃a3` within [`SNAP_DEG`] of the axial direction `d`.
fn snap(grid: &CellGrid, d: &Vector3<f64>) -> Option<([i32; 3], Vector3<f64>)> {
    let (a1, a3) = (grid.lattice.a(0), grid.lattice.a(2));
    let mut best: Option<(f64, [i32; 3], Vector3<f64>)> = None;
    for m1 in -SNAP_MAX_COEFF..=SNAP_MAX_COEFF {
        for m3 in 0..=SNAP_MAX_COEFF {
            if (m1 == 0 && m3 == 0) || gcd(m1, m3) != 1 || (m3 == 0 && m1 < 0) {
                continue;
            }
            let v = a1 * m1 as f64 + a3 * m3 as f64;
            let angle = (v.normalize().dot(d).abs()).min(1.0).acos().to_degrees();
            if angle <= SNAP_DEG && best.as_ref().is_none_or(|b| v.norm() < b.0) {
                best = Some((v.norm(), [m1, 0, m3], v.normalize()));
            }
        }
    }
    best.map(|(_, m, v)| (m, v))
}

/// The two families' directions in the layer plane of `grid`'s lattice (module documentation);
/// `reference` = the (warp, weft) directions that name them, `r` the structure tensor's window
/// half-width in samples. An error when the cell shows fewer than two in-plane orientations.
pub fn in_plane_directions(
    grid: &CellGrid,
    cell: ArrayView3<f32>,
    r: usize,
    reference: (Vector3<f64>, Vector3<f64>),
) -> Result<InPlaneDirections> {
    let local = local_orientations(grid, cell, r)?;
    let (a1, a3) = (grid.lattice.a(0), grid.lattice.a(2));
    let n = a1.cross(&a3).normalize();
    let e_a = a1.normalize();
    let e_b = n.cross(&e_a);
    let bin_width = std::f64::consts::PI / BINS as f64;
    let mut hist = vec![0.0f64; BINS];
    let mut samples: Vec<(f64, f64)> = Vec::with_capacity(local.len());
    for (v, w) in &local {
        let u = v - n * v.dot(&n);
        let weight = w * u.norm_squared();
        if !(weight > 0.0 && weight.is_finite()) {
            continue;
        }
        let phi = u.dot(&e_b).atan2(u.dot(&e_a)).rem_euclid(std::f64::consts::PI);
        hist[((phi / bin_width) as usize).min(BINS - 1)] += weight;
        samples.push((phi, weight));
    }
    let sigma = SMOOTH_DEG.to_radians() / bin_width;
    let reach = (4.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-reach..=reach).map(|k| (-((k * k) as f64) / (2.0 * sigma * sigma)).exp()).collect();
    let smooth: Vec<f64> = (0..BINS as isize)
        .map(|i| (-reach..=reach).zip(&kernel).map(|(k, w)| w * hist[(i + k).rem_euclid(BINS as isize) as usize]).sum())
        .collect();
    let axial_distance = |a: f64, b: f64| {
        let d = (a - b).rem_euclid(std::f64::consts::PI);
        d.min(std::f64::consts::PI - d)
    };
    let maxima: Vec<usize> = (0..BINS)
        .filter(|&i| {
            smooth[i] > 0.0 && smooth[i] >= smooth[(i + BINS - 1) % BINS] && smooth[i] > smooth[(i + 1) % BINS]
        })
        .collect();
    let first = *maxima.iter().max_by(|&&a, &&b| smooth[a].total_cmp(&smooth[b])).ok_or_else(|| {
        Error::Data("in-plane directions: the cell has no oriented structure (flat grey levels)".into())
    })?;
    let centre = |i: usize| (i as f64 + 0.5) * bin_width;
    if log::log_enabled!(log::Level::Debug) {
        let mut top = maxima.clone();
        top.sort_by(|&a, &b| smooth[b].total_cmp(&smooth[a]));
        for &i in top.iter().take(8) {
            log::debug!(
                "in-plane orientation peak at {:.1}° from a1: {:.3} of the highest",
                centre(i).to_degrees(),
                smooth[i] / smooth[first]
            );
        }
    }
    let second = maxima
        .iter()
        .copied()
        .filter(|&i| axial_distance(centre(i), centre(first)) >= MIN_SEPARATION_DEG.to_radians())
        .filter(|&i| smooth[i] >= MIN_PEAK_RATIO * smooth[first])
        .max_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))
        .ok_or_else(|| {
            Error::Data(format!(
                "in-plane directions: the fibre orientations have one peak only (no second at least {MIN_SEPARATION_DEG}° \
                 from the first): the cell shows one yarn family; give the directions with --directions given"
            ))
        })?;
    let refine = |peak: f64| -> f64 {
        let (mut s, mut c) = (0.0, 0.0);
        for &(phi, w) in &samples {
            if axial_distance(phi, peak) <= REFINE_DEG.to_radians() {
                s += w * (2.0 * phi).sin();
                c += w * (2.0 * phi).cos();
            }
        }
        if s == 0.0 && c == 0.0 {
            peak
        } else {
            0.5 * s.atan2(c)
        }
    };
    let direction = |phi: f64| e_a * phi.cos() + e_b * phi.sin();
    let mut found = [first, second].map(|i| {
        let d = direction(refine(centre(i)));
        match snap(grid, &d) {
            Some((m, v)) => (v, Some(m)),
            None => (d, None),
        }
    });
    let (dw, dt) = (reference.0.normalize(), reference.1.normalize());
    let keep =
        found[0].0.dot(&dw).abs() + found[1].0.dot(&dt).abs() >= found[0].0.dot(&dt).abs() + found[1].0.dot(&dw).abs();
    if !keep {
        found.swap(0, 1);
    }
    let sign = |v: Vector3<f64>, d: &Vector3<f64>| if v.dot(d) < 0.0 { -v } else { v };
    let sign_m = |m: Option<[i32; 3]>, v: &Vector3<f64>, d: &Vector3<f64>| {
        m.map(|m| if v.dot(d) < 0.0 { m.map(|c| -c) } else { m })
    };
    let (warp, weft) = (sign(found[0].0, &dw), sign(found[1].0, &dt));
    Ok(InPlaneDirections {
        warp: warp.into(),
        weft: weft.into(),
        warp_lattice_vector: sign_m(found[0].1, &found[0].0, &dw),
        weft_lattice_vector: sign_m(found[1].1, &found[1].0, &dt),
        peak_ratio: smooth[second] / smooth[first],
        separation_deg: warp.dot(&weft).abs().min(1.0).acos().to_degrees(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;
    use ndarray::Array3;

    /// Crimped rods of two families along lattice vectors of an oblique cell: the crimp tilts the
    /// rods' local orientation by up to ±30° out of the layer plane, the in-plane peaks stay on
    /// the rods' period vectors.
    #[test]
    fn finds_strongly_crimped_families_on_their_lattice_vectors() {
        let lattice = Lattice::new([[40.0, 0.0, 12.0], [0.0, 24.0, 0.0], [-9.0, 0.0, 40.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [40, 24, 40]).unwrap();
        let cell = Array3::from_shape_fn(grid.dim(), |(k, j, i)| {
            let (c1, c2, c3) = (i as f64, j as f64, k as f64);
            // Crimp amplitude 3.7 samples over a period of 40: slope 2π·3.7/40 ≈ 0.58 (30°).
            let crimp = |along: f64| 3.7 * (along * std::f64::consts::TAU / 40.0).sin();
            let rod = |u: f64, v: f64, r: f64| if u * u + v * v < r * r { 0.8 } else { 0.2 };
            let weft = rod(c2 - 6.0 - crimp(c1), (c3 - 10.0).rem_euclid(20.0) - 10.0, 3.5);
            let warp = rod(c2 - 17.0 + crimp(c3), (c1 - 10.0).rem_euclid(20.0) - 10.0, 3.5);
            f64::max(weft, warp) as f32
        });
        let d = in_plane_directions(&grid, cell.view(), 1, (Vector3::z(), Vector3::x())).unwrap();
        assert_eq!(d.weft_lattice_vector, Some([1, 0, 0]), "{d:?}");
        assert_eq!(d.warp_lattice_vector, Some([0, 0, 1]), "{d:?}");
        let angle = |a: [f64; 3], b: Vector3<f64>| Vector3::from(a).dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle(d.weft, lattice.a(0).normalize()) < 1e-4);
        assert!(angle(d.warp, lattice.a(2).normalize()) < 1e-4);
    }

    #[test]
    fn one_family_is_an_error() {
        let lattice = Lattice::new([[30.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 30.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [30, 20, 30]).unwrap();
        let cell = Array3::from_shape_fn(grid.dim(), |(k, j, _)| {
            let (u, v) = (j as f64 - 10.0, (k as f64 - 15.0).rem_euclid(15.0) - 7.5);
            if u * u + v * v < 16.0 {
                0.8f32
            } else {
                0.2
            }
        });
        let e = in_plane_directions(&grid, cell.view(), 1, (Vector3::z(), Vector3::x())).unwrap_err();
        assert!(e.to_string().contains("one peak"), "{e}");
    }
}
