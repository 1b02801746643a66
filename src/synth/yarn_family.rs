//! The size and section shape of one family of yarns in a design, with a size factor per yarn.

use serde::{Deserialize, Serialize};

use super::weave::Section;
use crate::error::{Error, Result};

/// Semi-axes `[width, thickness]` (voxels) and section shape of a family; yarn `j` of the family
/// has semi-axes `scale[j] · semi_axes` (all 1 when `scale` is empty; what `j` counts is the
/// design's: a yarn, a layer or a binder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YarnFamily {
    pub semi_axes: [f64; 2],
    #[serde(default, skip_serializing_if = "Section::is_ellipse")]
    pub section: Section,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scale: Vec<f64>,
}

impl YarnFamily {
    /// The semi-axes of yarn `j`.
    pub fn semi_axes_of(&self, j: usize) -> [f64; 2] {
        let k = if self.scale.is_empty() { 1.0 } else { self.scale[j] };
        [self.semi_axes[0] * k, self.semi_axes[1] * k]
    }

    /// An error naming `key` when the family cannot work for `count` yarns.
    pub fn check(&self, key: &str, count: usize) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(format!("{key}: {m}")));
        if !self.semi_axes.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad(format!("semi_axes {:?} must be positive", self.semi_axes));
        }
        if !self.scale.is_empty() && self.scale.len() != count {
            return bad(format!("scale has {} values for {count} yarns", self.scale.len()));
        }
        if !self.scale.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad(format!("scale {:?} must be positive", self.scale));
        }
        for j in 0..count {
            if let Some(m) = self.section.check(self.semi_axes_of(j)) {
                return bad(m);
            }
        }
        Ok(())
    }
}
