//! Nested-dissection elimination order of the structured node grid, for the Cholesky factor.
//!
//! The correlation system couples two nodes whose grid offsets are all within `±2` (the 2-ring
//! of the equilibrium gap, see [`sparse_pattern`](super::sparse_pattern)). A slab of two node
//! planes across a box of nodes therefore separates the two halves on either side: no entry of
//! the matrix joins them. Recursively, each box is cut across its longest axis in the middle, the
//! two halves are ordered first (each by the same rule) and the separator last; boxes of at most
//! [`LEAF_NODES`] nodes, or too thin to cut, keep the natural order. Eliminating the halves before
//! their separator confines the fill of each half to itself and the separator, which is what
//! makes the factor of a 3D grid smaller than under a general-purpose minimum-degree order
//! (George, "Nested dissection of a regular finite element mesh", 1973).
//!
//! The five unknowns of a node stay together and in their order (`dof = 5 n + k`).

use super::sparse_pattern::DOFS_PER_NODE;

/// Boxes of at most this many nodes are not cut further.
pub const LEAF_NODES: usize = 48;

/// Thickness of a separator, in node planes (the reach of the 2-ring coupling).
const SEPARATOR: usize = 2;

/// The nodes of a `dims` = (x, y, z) node grid (index `i + nx (j + ny k)`) in elimination order.
pub fn node_order(dims: [usize; 3]) -> Vec<usize> {
    let mut order = Vec::with_capacity(dims.iter().product());
    dissect(dims, [0, 0, 0], dims, &mut order);
    order
}

fn push_box(dims: [usize; 3], lo: [usize; 3], hi: [usize; 3], order: &mut Vec<usize>) {
    for k in lo[2]..hi[2] {
        for j in lo[1]..hi[1] {
            for i in lo[0]..hi[0] {
                order.push(i + dims[0] * (j + dims[1] * k));
            }
        }
    }
}

fn dissect(dims: [usize; 3], lo: [usize; 3], hi: [usize; 3], order: &mut Vec<usize>) {
    let ext = [0, 1, 2].map(|a| hi[a] - lo[a]);
    let count: usize = ext.iter().product();
    if count == 0 {
        return;
    }
    let axis = (0..3).max_by_key(|&a| (ext[a], 2 - a)).unwrap_or(0);
    // A cut needs at least one plane on each side of the separator.
    if count <= LEAF_NODES || ext[axis] < SEPARATOR + 2 {
        push_box(dims, lo, hi, order);
        return;
    }
    let mid = lo[axis] + (ext[axis] - SEPARATOR) / 2;
    let (mut left_hi, mut right_lo, mut sep_lo, mut sep_hi) = (hi, lo, lo, hi);
    left_hi[axis] = mid;
    right_lo[axis] = mid + SEPARATOR;
    sep_lo[axis] = mid;
    sep_hi[axis] = mid + SEPARATOR;
    dissect(dims, lo, left_hi, order);
    dissect(dims, right_lo, hi, order);
    // The separator's own nodes, in the same recursive order (its block fills in any case).
    dissect(dims, sep_lo, sep_hi, order);
}

/// The unknown permutation of the node order: `forward[new] = old` and `inverse[old] = new`,
/// five unknowns per node kept together.
pub fn dof_permutation(dims: [usize; 3]) -> (Vec<usize>, Vec<usize>) {
    let nodes = node_order(dims);
    let n = DOFS_PER_NODE * nodes.len();
    let mut forward = Vec::with_capacity(n);
    for &a in &nodes {
        forward.extend((0..DOFS_PER_NODE).map(|k| DOFS_PER_NODE * a + k));
    }
    let mut inverse = vec![0; n];
    for (new, &old) in forward.iter().enumerate() {
        inverse[old] = new;
    }
    (forward, inverse)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_permutation_whose_halves_never_touch_before_their_separator() {
        for dims in [[1, 1, 1], [2, 3, 1], [17, 9, 17], [26, 8, 26], [5, 40, 3]] {
            let order = node_order(dims);
            let n: usize = dims.iter().product();
            let mut seen = vec![false; n];
            for &a in &order {
                assert!(!seen[a], "node {a} twice in {dims:?}");
                seen[a] = true;
            }
            assert_eq!(order.len(), n);
            let (fwd, inv) = dof_permutation(dims);
            assert!((0..fwd.len()).all(|i| inv[fwd[i]] == i));
        }
        // Top-level cut of a 17 × 9 × 17 grid: along x (longest, first), separator x in {7, 8};
        // the left half (x < 7) comes first, then the right half (x > 8), then the separator.
        let dims = [17, 9, 17];
        let order = node_order(dims);
        let x_of = |a: usize| a % dims[0];
        let left = 7 * 9 * 17;
        let right = 8 * 9 * 17;
        assert!(order[..left].iter().all(|&a| x_of(a) < 7));
        assert!(order[left..left + right].iter().all(|&a| x_of(a) > 8));
        assert!(order[left + right..].iter().all(|&a| x_of(a) == 7 || x_of(a) == 8));
    }
}
