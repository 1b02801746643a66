//! Cross-section semi-axes measured on the cell along a fitted centreline by half-level crossings:
//! the start of the blurred-ellipse fit of [`super::section_fit`], and the fallback when it fails.
//! (For a thin section the width found here falls inside the blurred tip, the thickness above
//! the truth where the yarn's own level is lowered by the blur; the fit corrects both.)
//!
//! Width: see below. Thickness: the same walk along `±e_v`, at the half level between the yarn's
//! median centreline level and the lowest value before the profile rises into a neighbour.
//!
//! At `n` parameters along the yarn, in the plane normal to the tangent with the axes of
//! [`super::elliptical_mode::slice_frame`], the grey level is followed from the centre outwards
//! along `±e_u` and `±e_v` until it falls below the half level `(plateau + background)/2` between the yarns' grey level
//! and the background (the medians of the cell's two Otsu classes): the half-maximum of a
//! blurred edge, also for yarns thinner than the blur whose own peak stays below the plateau; where the
//! profile rises into a neighbour in contact before reaching it, the half level between the
//! plateau and the minimum reached is used instead, and that side counts only when the other side
//! is in contact too. The crossing is interpolated linearly between samples a quarter voxel apart. The semi-axis is the
//! median over the parameters of the half distance between the two crossings (the half-maximum
//! width of a blurred edge is the edge's position to within a tenth of a voxel for PSF σ ≈ 1).

use nalgebra::Vector3;

use super::elliptical_mode::slice_frame;
use super::template_match::Field;
use super::yarn_model::YarnModel;

/// Width and thickness semi-axes of `yarn` in `field`, or `None` when no section could be
/// measured (every profile stayed above the half level within `reach` voxels).
pub fn measure_semi_axes<F: Field + ?Sized>(
    field: &F,
    yarn: &YarnModel,
    plateau: f64,
    background: f64,
    reach: f64,
    n: usize,
) -> Option<[f64; 2]> {
    let mut widths = Vec::with_capacity(n);
    let mut thicknesses = Vec::with_capacity(n);
    let ts: Vec<f64> = (0..n).map(|k| (k as f64 + 0.5) / n as f64).collect();
    let mut centre_values: Vec<f64> = ts
        .iter()
        .map(|&t| {
            let c = yarn.point(t);
            field.value([c.x, c.y, c.z])
        })
        .collect();
    let fc = median(&mut centre_values)?;
    for &t in &ts {
        let c = yarn.point(t).coords;
        let (eu, ev, _) = slice_frame(&yarn.derivative(t));
        // The mean of both sides when both are alike; the clean side when the other touches a
        // neighbour (a neighbour's blur biases the crossing there).
        let half = |dir: Vector3<f64>| -> Option<f64> {
            let h = crossing(field, &c, &dir, plateau, background, reach);
            let l = crossing(field, &c, &(-dir), plateau, background, reach);
            match (h, l) {
                (Some((h, hc)), Some((l, lc))) if hc == lc => Some(0.5 * (h + l)),
                (Some((h, true)), _) | (_, Some((h, true))) => Some(h),
                (Some((h, false)), None) | (None, Some((h, false))) => Some(h),
                _ => None,
            }
        };
        if let Some(w) = half(eu) {
            widths.push(w);
        }
        // Thickness: the yarn's own (blur-lowered) level against the adjacent minimum, since
        // thin yarns in near contact through the thickness never fall to the background.
        if let (Some(h), Some(l)) = (
            crossing_local(field, &c, &ev, fc, background, reach),
            crossing_local(field, &c, &(-ev), fc, background, reach),
        ) {
            thicknesses.push(0.5 * (h + l));
        }
    }
    Some([median(&mut widths)?, median(&mut thicknesses)?])
}

/// The distance from `c` along `dir` at which the profile falls below `level`, and whether it
/// did so cleanly (`true`), or only relative to the minimum before it rises into a neighbour in
/// contact (`false`: the crossing of the half level between `plateau` and that minimum).
fn crossing<F: Field + ?Sized>(
    field: &F,
    c: &Vector3<f64>,
    dir: &Vector3<f64>,
    plateau: f64,
    background: f64,
    reach: f64,
) -> Option<(f64, bool)> {
    let step = 0.25;
    let level = 0.5 * (plateau + background);
    let rise = 0.15 * (plateau - background);
    let mut prof = vec![field.value([c.x, c.y, c.z])];
    let mut low = prof[0];
    let mut s = step;
    while s <= reach {
        let q = c + dir * s;
        let v = field.value([q.x, q.y, q.z]);
        prof.push(v);
        if v < level {
            return first_below(&prof, level, step).map(|d| (d, true));
        }
        low = low.min(v);
        if low < plateau - 0.25 * (plateau - background) && v > low + rise {
            // Rising into a neighbour before reaching the half level.
            return first_below(&prof, 0.5 * (plateau + low), step).map(|d| (d, false));
        }
        s += step;
    }
    None
}

/// The crossing of the half level between the yarn's own level `fc` and the lowest value met
/// before the profile rises again into a neighbour (the background when it does not).
fn crossing_local<F: Field + ?Sized>(
    field: &F,
    c: &Vector3<f64>,
    dir: &Vector3<f64>,
    fc: f64,
    background: f64,
    reach: f64,
) -> Option<f64> {
    let step = 0.25;
    let rise = 0.15 * (fc - background);
    let deep = fc - 0.4 * (fc - background);
    let mut prof = vec![field.value([c.x, c.y, c.z])];
    let mut low = prof[0];
    let mut s = step;
    while s <= reach {
        let q = c + dir * s;
        let v = field.value([q.x, q.y, q.z]);
        prof.push(v);
        low = low.min(v);
        if low < deep && v > low + rise {
            break;
        }
        s += step;
    }
    first_below(&prof, 0.5 * (fc + low.max(background)), step)
}

/// The distance, by linear interpolation, at which the profile `prof` (samples `step` apart,
/// the first at the centre) first falls below `level` after its first sample.
fn first_below(prof: &[f64], level: f64, step: f64) -> Option<f64> {
    let k = (1..prof.len()).find(|&k| prof[k] < level)?;
    let (a, b) = (prof[k - 1], prof[k]);
    let frac = if a > b { (a - level) / (a - b) } else { 0.5 };
    Some(step * ((k - 1) as f64 + frac))
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) })
}
