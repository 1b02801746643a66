//! Unit-cell segmentation: warp and weft yarn paths in the periodic cell (paper section 4). (Being written: issue 5.)
