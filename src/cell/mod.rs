//! The unit cell and the ideal periodic volume (paper section 3.2). (Being written: issue 4.)
