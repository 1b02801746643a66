//! The structured tetrahedral mesh of the registration and its P1 fields. (Being written: issue 6.)
