//! Sets of voxels that the correlation sums run over: a phase mask (one byte per voxel, non-zero
//! in the set) or a stage's voxel set (one bit per voxel, [`VoxelBits`]).
//!
//! Voxel `v` is the index `i + nx (j + ny k)` of voxel `(i, j, k)` in the `[z][y][x]` arrays of the
//! region (or of a block's box, through [`VoxelSet::from_voxel`]). A stage's set over the whole
//! region costs an eighth of a byte per voxel: 0.44 GB on a 3.5 G voxel scan, where a byte per
//! voxel was 3.5 GB.

use std::sync::atomic::{AtomicU64, Ordering};

/// A read-only view of a voxel set, indexed from some first voxel.
#[derive(Debug, Clone, Copy)]
pub enum VoxelSet<'a> {
    /// One byte per voxel, non-zero in the set (a phase mask).
    Bytes(&'a [u8]),
    /// One bit per voxel: voxel `v` of the view is bit `offset + v` of `words` (bit `b` of word
    /// `b / 64` at position `b % 64`).
    Bits { words: &'a [AtomicU64], offset: usize },
}

impl<'a> VoxelSet<'a> {
    /// Whether voxel `v` of the view is in the set.
    #[inline(always)]
    pub fn contains(&self, v: usize) -> bool {
        match *self {
            VoxelSet::Bytes(b) => b[v] != 0,
            VoxelSet::Bits { words, offset } => {
                let b = offset + v;
                (words[b >> 6].load(Ordering::Relaxed) >> (b & 63)) & 1 != 0
            }
        }
    }

    /// The view of the same set starting at voxel `start` of this one.
    pub fn from_voxel(&self, start: usize) -> VoxelSet<'a> {
        match *self {
            VoxelSet::Bytes(b) => VoxelSet::Bytes(&b[start..]),
            VoxelSet::Bits { words, offset } => VoxelSet::Bits { words, offset: offset + start },
        }
    }
}

/// A set of voxels, one bit each, which parallel tasks may fill at once (bits are set by atomic
/// `or`, so tasks whose voxel runs share a word do not race).
#[derive(Debug, Default)]
pub struct VoxelBits {
    words: Vec<AtomicU64>,
    len: usize,
}

impl VoxelBits {
    /// Makes the set hold `len` voxels, none of them in it (reusing the storage).
    pub fn clear_to(&mut self, len: usize) {
        let n = len.div_ceil(64);
        self.words.truncate(n);
        for w in &mut self.words {
            *w.get_mut() = 0;
        }
        self.words.resize_with(n, || AtomicU64::new(0));
        self.len = len;
    }

    /// Voxels the set can hold.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the set holds no voxel at all (of any membership).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Puts voxel `v` in the set.
    #[inline(always)]
    pub fn insert(&self, v: usize) {
        debug_assert!(v < self.len);
        self.words[v >> 6].fetch_or(1 << (v & 63), Ordering::Relaxed);
    }

    /// Whether voxel `v` is in the set.
    #[inline(always)]
    pub fn contains(&self, v: usize) -> bool {
        self.view().contains(v)
    }

    /// Voxels in the set.
    pub fn count(&self) -> u64 {
        self.words.iter().map(|w| w.load(Ordering::Relaxed).count_ones() as u64).sum()
    }

    /// The set as a view from its first voxel.
    pub fn view(&self) -> VoxelSet<'_> {
        VoxelSet::Bits { words: &self.words, offset: 0 }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        8 * self.words.capacity()
    }
}

impl PartialEq for VoxelBits {
    fn eq(&self, other: &Self) -> bool {
        self.len == other.len
            && self.words.iter().zip(&other.words).all(|(a, b)| a.load(Ordering::Relaxed) == b.load(Ordering::Relaxed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn bits_set_in_parallel_runs_read_back_as_set() {
        let mut s = VoxelBits::default();
        s.clear_to(1000);
        // Runs of 37 voxels share words at their ends; every third voxel of each run is set.
        (0..1000usize).collect::<Vec<_>>().par_chunks(37).for_each(|run| {
            for &v in run.iter().filter(|&&v| v % 3 == 0) {
                s.insert(v);
            }
        });
        assert_eq!(s.count(), (0..1000).filter(|v| v % 3 == 0).count() as u64);
        for v in 0..1000 {
            assert_eq!(s.contains(v), v % 3 == 0, "{v}");
            assert_eq!(s.view().from_voxel(100).contains(v.saturating_sub(100)), (v.max(100)) % 3 == 0);
        }
        // Cleared and reused: empty, of the new length.
        s.clear_to(70);
        assert_eq!((s.len(), s.count()), (70, 0));
        let bytes = [0u8, 3, 0, 1];
        let b = VoxelSet::Bytes(&bytes);
        assert!(!b.contains(0) && b.contains(1) && b.from_voxel(2).contains(1));
    }
}
