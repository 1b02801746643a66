//! Global finite-element digital volume correlation of the ideal volume onto the real one. (Being written: issue 6.)
