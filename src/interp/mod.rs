//! Interpolation of volumes: trilinear and cubic B-spline, with gradients, and affine resampling. (Being written: issue 2.)
