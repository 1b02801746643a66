//! Otsu's threshold of a grey-level histogram: the cut between two classes that maximises the
//! between-class variance
//!
//! `σ_b²(t) = w₀(t) w₁(t) (μ₀(t) − μ₁(t))²`,
//!
//! with `w₀`, `μ₀` the count and mean bin index of the bins below `t`, `w₁`, `μ₁` of the others.
//! The segmentation reads the cell's background and yarn levels from its two classes, the
//! registration's phase mask the reference's two phases.

/// The number of leading bins of the dark class: the `t` in `1..hist.len()` of largest `σ_b²`
/// (the first of equal ones; half the bins when no cut leaves both classes non-empty).
pub fn otsu_cut(hist: &[f64]) -> usize {
    let total: f64 = hist.iter().sum();
    let sum_all: f64 = hist.iter().enumerate().map(|(i, h)| i as f64 * h).sum();
    let (mut w0, mut s0, mut best, mut cut) = (0.0, 0.0, -1.0, hist.len() / 2);
    for (i, h) in hist.iter().enumerate() {
        w0 += h;
        s0 += i as f64 * h;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let between = w0 * w1 * (s0 / w0 - (sum_all - s0) / w1).powi(2);
        if between > best {
            best = between;
            cut = i + 1;
        }
    }
    cut
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_separated_classes_are_cut_between_them() {
        // 30 counts at bins 2–3, 10 at bins 8–9: any cut in 4..=8 separates them; σ_b² is the
        // same there, so the first, 4.
        let mut h = vec![0.0; 12];
        h[2] = 10.0;
        h[3] = 20.0;
        h[8] = 5.0;
        h[9] = 5.0;
        assert_eq!(otsu_cut(&h), 4);
        // Between-class variance against a cut inside the first class, by the formula.
        let var = |t: usize| {
            let (w0, w1) = (h[..t].iter().sum::<f64>(), h[t..].iter().sum::<f64>());
            let m0 = h[..t].iter().enumerate().map(|(i, x)| i as f64 * x).sum::<f64>() / w0;
            let m1 = h[t..].iter().enumerate().map(|(i, x)| (i + t) as f64 * x).sum::<f64>() / w1;
            w0 * w1 * (m0 - m1).powi(2)
        };
        assert!(var(4) > var(3));
        // A single occupied bin: no cut leaves two classes, half the bins.
        let mut one = vec![0.0; 10];
        one[7] = 3.0;
        assert_eq!(otsu_cut(&one), 5);
    }
}
