//! The generator compiled from a [`SynthConfig`]: the lattice, the cell yarns with their copies
//! in the region (each with a label id), and the displacement.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::config::SynthConfig;
use super::displacement::Displacement;
use super::interlock;
use super::weave::{CellYarn, Hit, YarnSet};
use crate::error::{Error, Result};
use crate::lattice::Lattice;

/// One yarn of the region: a lattice translate of a cell yarn, with its label id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct YarnCopy {
    /// Label id in `labels.tif` and `yarn_id` in `yarns.csv` (from 1; 0 is between yarns).
    pub id: u16,
    /// Index of the cell yarn it translates.
    pub cell_yarn: u32,
    /// The translation in lattice units (coefficients of a1, a2, a3).
    pub translation: [i32; 3],
}

/// Dense table from `(cell yarn, m)` to label id.
#[derive(Debug, Clone)]
struct IdTable {
    lo: [i32; 2],
    dims: [usize; 2],
    ids: Vec<u16>,
}

/// The compiled generator.
#[derive(Debug, Clone)]
pub struct Model {
    pub config: SynthConfig,
    pub lattice: Lattice,
    pub yarns: YarnSet,
    pub displacement: Displacement,
    /// Every yarn that reaches the region, deformed or not.
    pub copies: Vec<YarnCopy>,
    tables: Vec<IdTable>,
    /// Largest |u| over the region plus a margin: how far reference points stray outside it.
    pub reach: f64,
}

/// Samples per period of the cell centrelines stored in the truth.
pub const CENTRELINE_SAMPLES: usize = 256;

impl Model {
    /// Compiles `cfg`: builds the cell yarns, checks that the displacement is invertible over the
    /// region, and numbers the yarns that reach the region.
    pub fn new(cfg: &SynthConfig) -> Result<Self> {
        cfg.validate()?;
        let lattice = Lattice::new(cfg.lattice, cfg.lattice_origin)?;
        let w = &cfg.weave;
        let mut cell_yarns: Vec<CellYarn> = match (&w.interlock, &w.woven_ply, &w.binder_weave) {
            (Some(design), _, _) => interlock::build(&lattice, design)?,
            (_, Some(design), _) => design.build(&lattice)?,
            (_, _, Some(design)) => design.build(&lattice)?,
            _ => w.yarns.clone(),
        };
        for (i, y) in cell_yarns.iter_mut().enumerate() {
            if y.id as usize != i {
                return Err(Error::InvalidInput(format!(
                    "cell yarn {i} has id {}: ids must be 0, 1, 2, … in order",
                    y.id
                )));
            }
            y.sample_centreline(&lattice, CENTRELINE_SAMPLES);
        }
        let margin = cfg.imaging.edge_width / 2.0 + 0.5;
        let yarns = YarnSet::new(lattice.clone(), cell_yarns, margin)?;
        let displacement = Displacement::new(&cfg.displacement, cfg.shape)?;
        let hi = Vector3::new(cfg.shape[0] as f64 - 1.0, cfg.shape[1] as f64 - 1.0, cfg.shape[2] as f64 - 1.0);
        let pad = Vector3::repeat(4.0);
        displacement.check_invertible(-pad, hi + pad)?;
        let mut umax: f64 = 0.0;
        let n = [8usize; 3];
        for k in 0..=n[2] {
            for j in 0..=n[1] {
                for i in 0..=n[0] {
                    let x = Vector3::new(i as f64 / 8.0 * hi.x, j as f64 / 8.0 * hi.y, k as f64 / 8.0 * hi.z);
                    umax = umax.max(displacement.u(&x).norm());
                }
            }
        }
        // |∇u| < 0.8, so |u| varies by less than 0.8·(grid step) between grid points.
        let step = (hi / 8.0).norm();
        let reach = umax + 0.8 * step + 2.0;
        let mut copies = Vec::new();
        let mut tables = Vec::new();
        let lo_box = Vector3::repeat(-reach - 1.0);
        let hi_box = hi + Vector3::repeat(reach + 1.0);
        for j in 0..yarns.yarns.len() {
            let radius = yarns.reach(j) + margin;
            let ms = yarns.copies_near_box(j, lo_box, hi_box, radius);
            let lo = [0, 1].map(|a| ms.iter().map(|m| m[a]).min().unwrap_or(0));
            let hi_m = [0, 1].map(|a| ms.iter().map(|m| m[a]).max().unwrap_or(-1));
            let dims = [0, 1].map(|a| (hi_m[a] - lo[a] + 1).max(0) as usize);
            let mut ids = vec![0u16; dims[0] * dims[1]];
            for m in ms {
                let id = copies.len() + 1;
                if id > u16::MAX as usize {
                    return Err(Error::InvalidInput(format!(
                        "the region holds more than {} yarns; the label volume is 16-bit",
                        u16::MAX
                    )));
                }
                ids[(m[0] - lo[0]) as usize * dims[1] + (m[1] - lo[1]) as usize] = id as u16;
                copies.push(YarnCopy { id: id as u16, cell_yarn: j as u32, translation: yarns.translation(j, m) });
            }
            tables.push(IdTable { lo, dims, ids });
        }
        Ok(Model { config: cfg.clone(), lattice, yarns, displacement, copies, tables, reach })
    }

    /// The label id of copy `m` of cell yarn `yarn` (0 when it does not reach the region).
    pub fn copy_id(&self, yarn: usize, m: [i32; 2]) -> u16 {
        let t = &self.tables[yarn];
        let (a, b) = (m[0] - t.lo[0], m[1] - t.lo[1]);
        if a < 0 || b < 0 || a as usize >= t.dims[0] || b as usize >= t.dims[1] {
            return 0;
        }
        t.ids[a as usize * t.dims[1] + b as usize]
    }

    /// The yarn copy (if any) nearest to reference point `x`, within the partial-volume margin.
    pub fn hit(&self, x: &Vector3<f64>) -> Option<Hit> {
        self.yarns.nearest(x)
    }

    /// The label at reference point `x`: the id of the yarn whose section contains it, or 0.
    pub fn label(&self, x: &Vector3<f64>) -> u16 {
        match self.yarns.nearest(x) {
            Some(h) if h.r <= 1.0 => self.copy_id(h.yarn, h.m),
            _ => 0,
        }
    }

    /// How many points of the grid of spacing `step` over the box `[lo, hi]` (reference
    /// coordinates) lie inside two yarns or more: 0 when the yarns do not interpenetrate.
    pub fn overlap_count(&self, lo: Vector3<f64>, hi: Vector3<f64>, step: f64) -> usize {
        use rayon::prelude::*;
        let n = (hi - lo).map(|d| (d / step).floor() as usize + 1);
        (0..n.z)
            .into_par_iter()
            .map(|k| {
                let mut count = 0;
                for j in 0..n.y {
                    for i in 0..n.x {
                        let x = lo + Vector3::new(i as f64, j as f64, k as f64) * step;
                        let mut inside = 0;
                        self.yarns.for_each_hit(&x, |h| inside += (h.r <= 1.0) as usize);
                        count += (inside > 1) as usize;
                    }
                }
                count
            })
            .sum()
    }
}
