//! Synthetic woven pseudo-CT with ground truth. (Being written: issue 2.)
