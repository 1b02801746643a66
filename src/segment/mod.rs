//! Unit-cell segmentation: warp and weft yarn paths in the periodic cell (paper section 4).
//!
//! [`segment_cell`] works on the unit cell of [`crate::cell`] as an exactly periodic function of
//! voxel position (the region's voxel coordinates):
//!
//! 1. warp yarns (along `warp_direction`, z by default): the elliptical mode
//!    ([`elliptical_mode`], semi-axes given or chosen by the best correlation), candidate positions
//!    on the slice through the cell's centre ([`template_match`]), slice-to-slice tracking until
//!    the path closes on a lattice image of its start, which gives the period vector
//!    ([`warp_tracking`]), the periodic Fourier fit ([`fourier_fit`]) and the measured section
//!    ([`section_size`]). A warp candidate whose slice-to-slice track loses the peak is followed instead by the
//!    least-cost closed path of [`periodic_dijkstra`] (see [`segment_family`] for why);
//! 2. weft yarns (along `weft_direction`, x by default): the warps erased by their wrapped
//!    ellipses ([`weft_heatmap`]), then the 3D correlation heatmap of the weft mode on the planes
//!    normal to the weft direction and the closed path of least cost through them, by Dijkstra
//!    with periodic boundaries, whose closure gives the period vector ([`periodic_dijkstra`]);
//!    the periodic fit and the measured section as for the warps;
//! 3. with [`SegmentOptions::retrack_first`] (default), the first family again on the cell with
//!    the second family erased, its mode chosen again there: where the families touch (thin warps
//!    against the wefts, as in the `hard` preset) the first tracking saw the neighbours, the
//!    second family did not;
//! 4. the sections ([`section_fit`]): a blurred ellipse fitted to each yarn's mean cross-section,
//!    the other family's yarns left out, started from the half-level crossings
//!    ([`section_size`]), measured once more with each family's final neighbours;
//! 5. the [`yarn_model::CellModel`], the JSON contract of the later stages, with the parameters
//!    used and whether each was given or estimated ([`yarn_model::SegmentationParameters`]).
//!
//! The periodic fit's harmonics are chosen per yarn by the least Bayesian information criterion
//! ([`fourier_fit::fit_periodic_chosen`]) unless [`SegmentOptions::harmonics`] is given.
//!
//! Yarns given by [`SegmentOptions::annotations`] are joined through the cell's faces and fitted
//! the same way ([`annotations`]) and take the place of tracking for those yarns: a candidate on
//! one of them is not tracked again. With [`SegmentOptions::auto_directions`] the two families'
//! directions are first estimated by the structure tensor ([`structure_tensor`]) and refined by
//! the period vectors of the yarns found ([`direction_estimate`]).
//!
//! With [`SegmentOptions::family_masks`] on, each family is tracked on the cell with the other
//! families' yarn samples set to the background level, the samples classified by their local
//! fibre direction ([`orientation_families`]; through-thickness binders, when the orientations
//! show them, kept with the warps): steps 1–3 then run on those cells, the sections are measured
//! on the cell as it is; with `Auto` (the default) the cell is segmented both ways and the
//! segmentation the confidence rates better kept.
//!
//! With [`SegmentOptions::first`] set to the wefts, the order of 1 and 2 is swapped: the wefts
//! are followed on the cell as it is, erased, and the warps searched on the masked cell.
//!
//! Candidates inside the section of a lattice image of a yarn already found are skipped.
//! Candidates are taken best correlation first; one that lies on a lattice image of a yarn already
//! found is the same yarn. A candidate that cannot be tracked is reported with where and why
//! ([`Segmentation::rejected`]); when the number of yarns of a kind is given and fewer are found,
//! that is an error listing the reasons. No partial track is ever fitted as a whole yarn.

pub mod annotations;
pub mod direction_estimate;
pub mod elliptical_mode;
pub mod figures;
pub mod figures_3d;
pub mod fourier_fit;
pub mod heatmap_figure;
pub mod in_plane_directions;
pub mod line_window;
pub mod orientation_families;
pub mod periodic_dijkstra;
pub mod quality;
pub mod section_fit;
pub mod section_size;
pub mod structure_tensor;
pub mod template_match;
pub mod volume_fraction;
pub mod warp_tracking;
pub mod weft_heatmap;
pub mod yarn_confidence;
pub mod yarn_model;

use nalgebra::{Point3, Vector3};
use ndarray::{Array3, ArrayView3};

use crate::cell::{CellGrid, CellIndex, PeriodicCell};
use crate::error::{Error, Result};
use crate::yarns::{Polyline, YarnKind};
use annotations::JoinedYarn;
use elliptical_mode::{slice_frame, EllipticalMode};
use fourier_fit::fit_periodic;
use periodic_dijkstra::{CorridorHeatmap, PathOptions, PathTracker};
use template_match::Field;
use warp_tracking::{inside_lattice_image_section, near_lattice_image, SliceTracker, Track, TrackOptions};
use yarn_model::{
    CellModel, FamilyParameters, ParameterSource, SegmentationParameters, YarnModel, YarnSource, FRAME, MODEL_VERSION,
};

/// Smallest semi-axis a section measurement may give, voxels (below it the measurement is
/// refused and the mode's semi-axes kept).
pub const MIN_SEMI_AXIS: f64 = 0.25;

/// The most harmonics the automatic choice considers.
pub const MAX_HARMONICS: usize = 8;

/// What to look for, per yarn family.
#[derive(Debug, Clone, PartialEq)]
pub struct FamilyOptions {
    /// Direction the family runs along, (x, y, z) (normalised on use).
    pub direction: [f64; 3],
    /// Semi-axes `[width, thickness]` of the mode; `None`: the best-correlating mode.
    pub semi_axes: Option<[f64; 2]>,
    /// Number of yarns of this family in the cell; `None`: every candidate that tracks.
    pub count: Option<usize>,
}

/// Segmentation parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentOptions {
    pub warp: FamilyOptions,
    pub weft: FamilyOptions,
    /// Harmonics of the periodic fit; `None`: chosen per yarn, up to [`MAX_HARMONICS`], by the
    /// least Bayesian information criterion ([`fourier_fit::fit_periodic_chosen`]).
    pub harmonics: Option<usize>,
    /// Least correlation for a candidate position.
    pub seed_ncc: f64,
    /// Dark surround of the mode, voxels.
    pub mode_margin: f64,
    /// Enlargement of each warp semi-axis when erasing the warps, voxels.
    pub mask_margin: f64,
    pub track: TrackOptions,
    /// The closed-path search of the wefts (and of warps the slice tracking loses).
    pub path: PathOptions,
    /// The family segmented first, on the cell as it is; its yarns are erased before the other
    /// family is searched. Warps by default, as in the paper (the wefts are the denser family);
    /// with [`SegmentOptions::retrack_first`] it is tracked again once the other is known.
    pub first: YarnKind,
    /// Track the first family again on the cell with the second erased, its mode chosen again
    /// there (unless given; the first mode when the new one finds fewer yarns), and keep that
    /// tracking when it finds as many yarns as the first. Where the families touch (thin warps
    /// against the wefts) the first tracking and measurement see the neighbours' blur; the second
    /// family, searched with the first erased, does not, and erasing it gives the first family
    /// the same clean cell.
    pub retrack_first: bool,
    /// Enlargement of each semi-axis of the second family when erasing it for the first family's
    /// second tracking, voxels: smaller than `mask_margin`, since the second family was found
    /// and measured on a cell without the first and its sections are accurate, while the first
    /// family's yarns touch them and must not be cut.
    pub retrack_mask_margin: f64,
    /// The mean sections leave out the other family's erased sections enlarged by this much more,
    /// voxels: the blurred edge of a neighbour in contact reaches past its erased ellipse.
    pub section_exclusion: f64,
    /// Annotated yarns, region coordinates ([`annotations::read_annotations`]).
    pub annotations: Vec<Polyline>,
    /// Estimate both families' directions ([`in_plane_directions`], then refined by the yarns'
    /// period vectors), the given ones only naming them (default); `false`: track along the
    /// given directions.
    pub auto_directions: bool,
    /// Track each family on the cell with the other families' samples, classified by their
    /// fibre direction ([`orientation_families`]), set to the background level (`On`), on the
    /// cell as it is (`Off`), or both and keep the better by the confidence (`Auto`, default).
    pub family_masks: orientation_families::FamilyMasks,
    /// Smoothing passes before the gradients of the family classification.
    pub family_derivative: usize,
    /// Window half-width of the family classification's structure tensor, cell samples.
    pub family_window: usize,
    /// Half-length of the family classification's line window along each family's direction,
    /// voxels (0, the default: the point tensor; [`orientation_families::ALONG`] the line window,
    /// docs/segmentation_quality.md).
    pub family_along: f64,
    /// Least contrast for a sample to be classified ([`orientation_families::MIN_CONTRAST`]).
    pub family_contrast: f64,
}

impl Default for SegmentOptions {
    fn default() -> Self {
        SegmentOptions {
            warp: FamilyOptions { direction: [0.0, 0.0, 1.0], semi_axes: None, count: None },
            weft: FamilyOptions { direction: [1.0, 0.0, 0.0], semi_axes: None, count: None },
            harmonics: None,
            seed_ncc: 0.5,
            mode_margin: 2.0,
            mask_margin: 0.75,
            track: TrackOptions::default(),
            path: PathOptions::default(),
            first: YarnKind::Warp,
            retrack_first: true,
            retrack_mask_margin: 0.4,
            section_exclusion: 1.0,
            annotations: Vec::new(),
            auto_directions: true,
            family_masks: orientation_families::FamilyMasks::Auto,
            family_derivative: orientation_families::DERIVATIVE,
            family_window: orientation_families::WINDOW,
            family_along: 0.0,
            family_contrast: orientation_families::MIN_CONTRAST,
        }
    }
}

/// One family's result.
#[derive(Debug, Clone)]
pub struct FamilyResult {
    pub kind: YarnKind,
    /// The mode's semi-axes used for tracking (given or chosen).
    pub mode_semi_axes: [f64; 2],
    /// The tracks of the yarns found, in the order of the model's yarns of this kind.
    pub tracks: Vec<Track>,
    /// Where the candidates were looked for: the slice through the cell's centre.
    pub seed_plane: template_match::SlicePlane,
    /// Per track, the correlation heatmap its closed path was found on (`None`: slice-tracked).
    pub heatmaps: Vec<Option<CorridorHeatmap>>,
    /// Per track, the blur σ of its section fit ([`section_fit`]; `None`: the fit failed).
    pub section_blur: Vec<Option<f64>>,
    /// Per track, the slice at which the slice tracking lost a warp that the closed path then
    /// followed (0 when it never closed; `None`: slice-tracked, a weft, or annotated).
    pub lost_at: Vec<Option<usize>>,
}

/// Everything [`segment_cell`] finds.
#[derive(Debug, Clone)]
pub struct Segmentation {
    pub model: CellModel,
    pub warp: FamilyResult,
    pub weft: FamilyResult,
    /// The family segmented first (on the cell as it is).
    pub first: YarnKind,
    /// The cell with the first family's yarns erased (`[c₃][c₂][c₁]`), where the other family
    /// was searched.
    pub masked: Array3<f32>,
    /// With [`SegmentOptions::retrack_first`]: the cell with the second family's yarns erased,
    /// where the first family was tracked again and measured (`None`: the first tracking kept).
    pub retracked_on: Option<Array3<f32>>,
    /// Background level (median of the dark class of the cell).
    pub background: f32,
    /// Candidates that were not yarns, with why.
    pub rejected: Vec<String>,
    /// The directions found by the structure tensor, when asked for.
    pub directions: Option<in_plane_directions::InPlaneDirections>,
    /// The annotated yarns as joined, warps then wefts, in the order of their models.
    pub annotated: Vec<JoinedYarn>,
    /// With [`SegmentOptions::family_masks`]: the samples per family.
    pub families: Option<orientation_families::FamilyCounts>,
}

/// Segments the unit cell `cell` (`[c₃][c₂][c₁]` on `grid`, counted from cell `anchor`).
pub fn segment_cell(
    grid: &CellGrid,
    anchor: CellIndex,
    cell: ArrayView3<f32>,
    options: &SegmentOptions,
) -> Result<Segmentation> {
    if options.auto_directions {
        return direction_estimate::segment_with_estimated_directions(grid, anchor, cell, options);
    }
    use orientation_families::FamilyMasks;
    if options.family_masks == FamilyMasks::Auto {
        let off =
            segment_cell(grid, anchor, cell, &SegmentOptions { family_masks: FamilyMasks::Off, ..options.clone() });
        let on = segment_cell(grid, anchor, cell, &SegmentOptions { family_masks: FamilyMasks::On, ..options.clone() });
        return match (off, on) {
            (Ok(off), Ok(on)) => {
                let (a, b) = (direction_estimate::merit(&off), direction_estimate::merit(&on));
                log::info!("family masks off: {a:?}, on: {b:?}");
                Ok(if b > a { on } else { off })
            }
            (Ok(s), Err(e)) | (Err(e), Ok(s)) => {
                log::info!("family masks: one of the two segmentations failed: {e}");
                Ok(s)
            }
            (Err(e), Err(_)) => Err(e),
        };
    }
    // Each family's cell: the other families' samples, by their fibre direction, erased.
    let families = if options.family_masks == FamilyMasks::On {
        let finite: Vec<f32> = cell.iter().copied().filter(|x| x.is_finite()).collect();
        let (_, _, threshold) = class_levels(&finite);
        Some(orientation_families::classify(
            grid,
            &cell.to_owned(),
            unit(options.warp.direction)?,
            unit(options.weft.direction)?,
            threshold,
            &orientation_families::ClassifyOptions {
                derivative: options.family_derivative,
                window: options.family_window,
                along: options.family_along,
                min_contrast: options.family_contrast,
            },
        )?)
    } else {
        None
    };
    segment_cell_with_families(grid, anchor, cell, options, families)
}

/// [`segment_cell`] along the given directions with the family of every sample given
/// (`families`, e.g. from labelled data; `None`: every family tracked on the cell as it is).
pub fn segment_cell_with_families(
    grid: &CellGrid,
    anchor: CellIndex,
    cell: ArrayView3<f32>,
    options: &SegmentOptions,
    families: Option<orientation_families::OrientationFamilies>,
) -> Result<Segmentation> {
    let data = cell.to_owned();
    if let Some(f) = &families {
        if f.labels.dim() != data.dim() {
            return Err(Error::InvalidInput(format!(
                "family labels of {:?} samples for a cell of {:?}",
                f.labels.dim(),
                data.dim()
            )));
        }
    }
    let joined = annotations::join_all(
        &grid.lattice,
        &options.annotations,
        &unit(options.warp.direction)?,
        &unit(options.weft.direction)?,
    )?;
    let (warp_given, weft_given): (Vec<JoinedYarn>, Vec<JoinedYarn>) =
        joined.into_iter().partition(|j| j.kind == YarnKind::Warp);
    let periodic = PeriodicCell::new(grid, anchor, cell)?;
    let (background, plateau) = two_levels(&data);
    let mut rejected = Vec::new();

    let first = options.first;
    let second = if first == YarnKind::Warp { YarnKind::Weft } else { YarnKind::Warp };
    let family_data = |k: YarnKind| match &families {
        Some(f) => f.family_cell(&data, k, background as f32),
        None => data.clone(),
    };
    let (first_data, second_data) = (family_data(first), family_data(second));
    let first_cell = PeriodicCell::new(grid, anchor, first_data.view())?;
    // The sections are measured on the cell as it is: the family cells' holes, where the
    // classification is wrong, bias the mean section (measured worse on the TexGen weaves).
    let fam_of = |k: YarnKind| if k == YarnKind::Warp { &options.warp } else { &options.weft };
    let given_of = |k: YarnKind| if k == YarnKind::Warp { &warp_given } else { &weft_given };
    let mut first_rejected = Vec::new();
    let (first_models, first_result) = segment_family(
        &first_cell,
        SectionField { cell: &periodic, erased: None },
        grid,
        anchor,
        first,
        fam_of(first),
        options,
        background,
        plateau,
        0,
        given_of(first),
        &mut first_rejected,
    )?;
    let (masked, erased) =
        weft_heatmap::mask_yarns(grid, anchor, &second_data, &first_models, options.mask_margin, background as f32);
    log::info!("{first} mask: {erased} of {} cell samples erased", data.len());
    let masked_cell = PeriodicCell::new(grid, anchor, masked.view())?;
    let erased_first = exclusion(grid, anchor, &data, &first_models, options.mask_margin + options.section_exclusion)?;
    let (mut second_models, mut second_result) = segment_family(
        &masked_cell,
        SectionField { cell: &periodic, erased: Some(&erased_first) },
        grid,
        anchor,
        second,
        fam_of(second),
        options,
        background,
        plateau,
        0,
        given_of(second),
        &mut rejected,
    )?;
    // The first family again, on the cell with the second erased.
    let mut refined_on = None;
    let retrack = if options.retrack_first {
        let (masked2, erased) = weft_heatmap::mask_yarns(
            grid,
            anchor,
            &first_data,
            &second_models,
            options.retrack_mask_margin,
            background as f32,
        );
        log::info!("{second} mask: {erased} of {} cell samples erased; {first} yarns tracked again", data.len());
        let cell2 = PeriodicCell::new(grid, anchor, masked2.view())?;
        let margin = options.retrack_mask_margin + options.section_exclusion;
        Some((masked2, cell2, exclusion(grid, anchor, &data, &second_models, margin)?))
    } else {
        None
    };
    let (mut first_models, mut first_result) = if let Some((masked2, cell2, erased_second)) = &retrack {
        // The mode chosen again on this cell (unless given): the first choice saw the neighbours;
        // when that finds fewer yarns, the first mode.
        let modes = [fam_of(first).semi_axes, Some(first_result.mode_semi_axes)];
        let mut kept = None;
        for mode in modes.iter().take(if fam_of(first).semi_axes.is_some() { 1 } else { 2 }) {
            let fam = FamilyOptions { semi_axes: *mode, ..fam_of(first).clone() };
            let mut again_rejected = Vec::new();
            match segment_family(
                cell2,
                SectionField { cell: &periodic, erased: Some(erased_second) },
                grid,
                anchor,
                first,
                &fam,
                options,
                background,
                plateau,
                0,
                given_of(first),
                &mut again_rejected,
            ) {
                Ok((m, r)) if m.len() >= first_models.len() => {
                    kept = Some((m, r, again_rejected));
                    break;
                }
                Ok((m, r)) => log::warn!(
                    "{first} yarns tracked again with the {:.1} x {:.1} mode: {} instead of {}",
                    r.mode_semi_axes[0],
                    r.mode_semi_axes[1],
                    m.len(),
                    first_models.len()
                ),
                Err(e) => log::warn!("{first} yarns tracked again: {e}"),
            }
        }
        match kept {
            Some((m, r, again_rejected)) => {
                first_rejected = again_rejected;
                refined_on = Some(masked2.clone());
                (m, r)
            }
            None => {
                // The first tracking, its sections measured again without the second family.
                log::warn!("{first} yarns: keeping the first tracking, measured on the cell with the {second}s erased");
                let mut models = first_models;
                let mut result = first_result;
                let sections = SectionField { cell: &periodic, erased: Some(erased_second) };
                remeasure_sections(cell2, sections, &mut models, &mut result.section_blur, plateau, background);
                (models, result)
            }
        }
    } else {
        (first_models, first_result)
    };
    rejected.splice(0..0, first_rejected);
    if let Some((_, cell2, _)) = &retrack {
        // The sections once more, each family with the other's final yarns left out: the second
        // family was measured beside the first family's first tracking, whose sections, measured
        // beside the second family, can be far off.
        let margin = options.retrack_mask_margin + options.section_exclusion;
        let erased = exclusion(grid, anchor, &data, &first_models, margin)?;
        let sections = SectionField { cell: &periodic, erased: Some(&erased) };
        remeasure_sections(
            &masked_cell,
            sections,
            &mut second_models,
            &mut second_result.section_blur,
            plateau,
            background,
        );
        let erased = exclusion(grid, anchor, &data, &second_models, margin)?;
        let sections = SectionField { cell: &periodic, erased: Some(&erased) };
        remeasure_sections(cell2, sections, &mut first_models, &mut first_result.section_blur, plateau, background);
    }
    let (mut warp_models, mut weft_models, warp, weft) = if first == YarnKind::Warp {
        (first_models, second_models, first_result, second_result)
    } else {
        (second_models, first_models, second_result, first_result)
    };
    // Warps first, then wefts.
    for (k, y) in warp_models.iter_mut().chain(weft_models.iter_mut()).enumerate() {
        y.id = k as u32;
    }
    let family = |f: &FamilyOptions, r: &FamilyResult, n: usize, annotated: usize| -> Result<FamilyParameters> {
        let source = |given: bool| if given { ParameterSource::Given } else { ParameterSource::Estimated };
        Ok(FamilyParameters {
            direction: unit(f.direction)?.into(),
            direction_source: ParameterSource::Given,
            count: n,
            count_source: source(f.count.is_some()),
            mode_semi_axes: r.mode_semi_axes,
            mode_semi_axes_source: source(f.semi_axes.is_some()),
            annotated,
        })
    };
    let parameters = SegmentationParameters {
        warp: family(&options.warp, &warp, warp_models.len(), warp_given.len())?,
        weft: family(&options.weft, &weft, weft_models.len(), weft_given.len())?,
        harmonics: options
            .harmonics
            .unwrap_or_else(|| warp_models.iter().chain(&weft_models).map(|y| y.harmonics.len()).max().unwrap_or(0)),
        harmonics_source: if options.harmonics.is_some() { ParameterSource::Given } else { ParameterSource::Estimated },
    };
    let mut model = CellModel {
        version: MODEL_VERSION,
        frame: FRAME.into(),
        lattice: grid.lattice.clone(),
        warp_direction: unit(options.warp.direction)?.into(),
        weft_direction: unit(options.weft.direction)?.into(),
        yarns: warp_models.into_iter().chain(weft_models).collect(),
        parameters: Some(parameters),
        quality: None,
        region: None,
    };
    model.validate()?;
    let paths = quality::followed_paths(&model, &warp, &weft);
    model.quality = Some(quality::assess(grid, anchor, data.view(), &model, &paths)?);
    let annotated = warp_given.into_iter().chain(weft_given).collect();
    Ok(Segmentation {
        model,
        warp,
        weft,
        first,
        masked,
        retracked_on: refined_on,
        background: background as f32,
        rejected,
        directions: None,
        annotated,
        families: families.map(|f| f.counts),
    })
}

/// Where the sections are measured: the cell as it is, and the indicator of the samples the
/// other family was erased from (1 erased, 0 kept), left out of the mean section.
#[derive(Clone, Copy)]
struct SectionField<'a> {
    cell: &'a PeriodicCell,
    erased: Option<&'a PeriodicCell>,
}

/// The periodic indicator of the sections of `yarns` enlarged by `margin` voxels: 1 inside, 0
/// elsewhere, on the cell grid of `data`.
fn exclusion(
    grid: &CellGrid,
    anchor: CellIndex,
    data: &Array3<f32>,
    yarns: &[YarnModel],
    margin: f64,
) -> Result<PeriodicCell> {
    let zeros = Array3::<f32>::zeros(data.dim());
    let (indicator, _) = weft_heatmap::mask_yarns(grid, anchor, &zeros, yarns, margin, 1.0);
    PeriodicCell::new(grid, anchor, indicator.view())
}

/// Measures the sections of `models` once more on `field` ([`measure_section`], started from
/// their current semi-axes), their fits' blurs into `blurs`.
fn remeasure_sections<F: Field>(
    field: &F,
    sections: SectionField<'_>,
    models: &mut [YarnModel],
    blurs: &mut [Option<f64>],
    plateau: f64,
    background: f64,
) {
    for (y, blur) in models.iter_mut().zip(blurs.iter_mut()) {
        let semi = y.semi_axes;
        *blur = measure_section(field, sections, y, semi, plateau, background);
    }
}

/// Half-sizes of the slice window that holds the cell's section: half the cell's extent along
/// each of `e_u`, `e_v`, plus two voxels.
fn slice_half(lattice: &crate::lattice::Lattice, eu: Vector3<f64>, ev: Vector3<f64>) -> [usize; 2] {
    [eu, ev].map(|e| {
        let h: f64 = (0..3).map(|i| lattice.a(i).dot(&e).abs()).sum::<f64>() / 2.0;
        h.ceil() as usize + 2
    })
}

fn unit(d: [f64; 3]) -> Result<Vector3<f64>> {
    let v = Vector3::from(d);
    if !(v.norm().is_finite() && v.norm() > 1e-9) {
        return Err(Error::InvalidInput(format!("yarn direction {d:?} is zero or not finite")));
    }
    Ok(v.normalize())
}

/// One yarn family: candidates on the slice through the cell's centre, each followed into a
/// closed track, fitted and measured.
///
/// Wefts are followed by the closed path of least cost ([`periodic_dijkstra`], paper 4.2). Warps
/// are followed slice to slice (paper 4.1, [`warp_tracking`]): cheap and, on cells where the
/// binder's crossings are gentle, as accurate. Where the crossings are steep (the binder climbs
/// more than a voxel per slice next to wefts in contact) the local maximum within the restricted
/// neighbourhood is ambiguous: a single wrong step takes the track onto a weft's section and no
/// choice of neighbourhood both follows the climb and excludes the neighbour. A candidate whose
/// track is lost is then followed by the closed path, which weighs every slice of the period at
/// once, so that a few ambiguous slices cannot pull it off the yarn, and closes exactly on the
/// start's lattice image.
#[allow(clippy::too_many_arguments)]
fn segment_family<F: Field>(
    field: &F,
    sections: SectionField<'_>,
    grid: &CellGrid,
    anchor: CellIndex,
    kind: YarnKind,
    fam: &FamilyOptions,
    options: &SegmentOptions,
    background: f64,
    plateau: f64,
    first_id: u32,
    annotated: &[JoinedYarn],
    rejected: &mut Vec<String>,
) -> Result<(Vec<YarnModel>, FamilyResult)> {
    let lattice = &grid.lattice;
    let (eu, ev, d) = slice_frame(&unit(fam.direction)?);
    let centre = grid.cell_centre(anchor);
    let half = slice_half(lattice, eu, ev);
    let plane = template_match::SlicePlane { centre, eu, ev };
    let semi = match fam.semi_axes {
        Some(s) => {
            if !(s.iter().all(|v| v.is_finite() && *v > 0.0)) {
                return Err(Error::InvalidInput(format!("{kind} mode semi-axes {s:?} must be positive")));
            }
            s
        }
        None => choose_mode(field, lattice, &plane, half, d, options),
    };
    log::info!("{kind} mode semi-axes {:.2} x {:.2}", semi[0], semi[1]);
    let mode = EllipticalMode::new(semi, options.mode_margin);
    let tracker = SliceTracker { field, lattice, mode: &mode, eu, ev, d, options: options.track.clone() };
    let paths =
        PathTracker { field, lattice, mode: &mode, eu, ev, d, corridor: [half[1]; 2], options: options.path.clone() };
    let candidates = tracker.seeds(centre, half, options.seed_ncc);
    let tol = semi[1].max(1.5);
    // Annotated yarns come first; a candidate on one of them is that yarn.
    let known: Vec<Vec<Point3<f64>>> = annotated.iter().map(|a| a.dense_points()).collect();
    let on_known = |p: &Point3<f64>| known.iter().any(|k| near_lattice_image(lattice, k, p, tol));
    let mut tracks: Vec<Track> = Vec::new();
    let mut heatmaps: Vec<Option<CorridorHeatmap>> = Vec::new();
    let mut lost_at: Vec<Option<usize>> = Vec::new();
    let mut failures = Vec::new();
    for (seed, ncc) in candidates {
        if fam.count.is_some_and(|n| tracks.len() + annotated.len() >= n) {
            break;
        }
        let sp = Point3::from(seed);
        if on_known(&sp)
            || tracks.iter().any(|t| {
                near_lattice_image(lattice, &t.points, &sp, tol)
                    || inside_lattice_image_section(lattice, &t.points, &sp, (eu, ev, d), semi)
            })
        {
            continue;
        }
        let at = format!("{kind} candidate at ({:.1}, {:.1}, {:.1}) (correlation {ncc:.2})", seed.x, seed.y, seed.z);
        let followed = match kind {
            YarnKind::Warp => tracker.track(seed).map(|t| (t, None, None)).or_else(|lost| {
                log::info!("{at}: slice tracking {lost}; following the closed path of least cost");
                let slice = match lost {
                    warp_tracking::TrackFailure::Lost { slice, .. } => slice,
                    warp_tracking::TrackFailure::NoClosure { .. } => 0,
                };
                paths
                    .track(seed)
                    .map(|(t, h)| (t, Some(h), Some(slice)))
                    .map_err(|e| format!("{lost}; closed path: {e}"))
            }),
            YarnKind::Weft => paths.track(seed).map(|(t, h)| (t, Some(h), None)).map_err(|e| e.to_string()),
        };
        match followed {
            Ok((track, heatmap, lost)) => {
                if !is_primitive(track.period) {
                    failures.push(format!("{at}: closed on {:?}, not a primitive lattice vector", track.period));
                    continue;
                }
                let dup = tracks.iter().any(|t| {
                    let near = track.points.iter().filter(|p| near_lattice_image(lattice, &t.points, p, tol)).count();
                    near * 10 > track.points.len() * 3
                }) || track.points.iter().filter(|p| on_known(p)).count() * 10 > track.points.len() * 3;
                if dup {
                    failures.push(format!("{at}: its track joins a yarn already found"));
                    continue;
                }
                tracks.push(track);
                heatmaps.push(heatmap);
                lost_at.push(lost);
            }
            Err(e) => failures.push(format!("{at}: {e}")),
        }
    }
    if let Some(n) = fam.count {
        if tracks.len() + annotated.len() < n {
            return Err(Error::Data(format!(
                "found {} of the {n} {kind} yarns asked for; {}",
                tracks.len() + annotated.len(),
                if failures.is_empty() { "no further candidate position".to_string() } else { failures.join("; ") }
            )));
        }
    }
    if tracks.is_empty() && annotated.is_empty() {
        return Err(Error::Data(format!(
            "no {kind} yarn could be tracked along ({:.2}, {:.2}, {:.2}) from the slice through the cell's centre; {}",
            d.x,
            d.y,
            d.z,
            if failures.is_empty() {
                format!("no correlation peak above {} with the {:.1} x {:.1} mode", options.seed_ncc, semi[0], semi[1])
            } else {
                failures.join("; ")
            }
        )));
    }
    rejected.extend(failures);
    let given = annotated.iter().map(|a| Track {
        points: a.points.clone(),
        ncc: vec![f64::NAN; a.points.len()],
        period: a.period,
        crossings: Vec::new(),
    });
    let sources: Vec<YarnSource> =
        annotated.iter().map(|_| YarnSource::Annotated).chain(tracks.iter().map(|_| YarnSource::Tracked)).collect();
    let tracks: Vec<Track> = given.chain(tracks).collect();
    let heatmaps: Vec<Option<CorridorHeatmap>> = annotated.iter().map(|_| None).chain(heatmaps).collect();
    let lost_at: Vec<Option<usize>> = annotated.iter().map(|_| None).chain(lost_at).collect();
    let mut models = Vec::new();
    let mut sigmas = Vec::new();
    for (k, (track, source)) in tracks.iter().zip(sources).enumerate() {
        let id = first_id + k as u32;
        let pv = lattice.voxel_from_cell()
            * Vector3::new(track.period[0] as f64, track.period[1] as f64, track.period[2] as f64);
        let fit = match options.harmonics {
            Some(h) => fit_periodic(&track.points, &pv, h),
            None => {
                let c = if source == YarnSource::Annotated { 1.0 } else { fourier_fit::CORRELATED_POINTS };
                fourier_fit::fit_periodic_chosen(&track.points, &pv, MAX_HARMONICS, c)
            }
        }
        .map_err(|e| Error::Data(format!("{kind} yarn {id}: periodic fit failed: {e}")))?;
        let mut y = YarnModel {
            id,
            kind,
            period: track.period,
            period_vector: pv.into(),
            start: fit.start,
            harmonics: fit.harmonics,
            semi_axes: semi,
            fit_rms: fit.rms,
            points: track.points.len(),
            source,
        };
        sigmas.push(measure_section(field, sections, &mut y, semi, plateau, background));
        models.push(y);
    }
    Ok((
        models,
        FamilyResult { kind, mode_semi_axes: semi, tracks, seed_plane: plane, heatmaps, section_blur: sigmas, lost_at },
    ))
}

/// The semi-axes of `y`: the half-level crossings on `field` ([`section_size`]; the mode's
/// `semi` when none is measurable), which start the fit of the blurred mean section on
/// `sections` ([`section_fit`]), which corrects them for the blur (the tips of thin sections,
/// their lowered level).
fn measure_section<F: Field>(
    field: &F,
    sections: SectionField<'_>,
    y: &mut YarnModel,
    semi: [f64; 2],
    plateau: f64,
    background: f64,
) -> Option<f64> {
    let (kind, id) = (y.kind, y.id);
    y.semi_axes = semi;
    let reach = 4.0 * semi[0].max(semi[1]);
    // A section narrower than a quarter voxel is no measurement (the crossings of a path off its
    // yarn, or of a yarn lost in its neighbours); the mode's semi-axes are kept then.
    let measurable = |s: &[f64; 2]| s.iter().all(|v| v.is_finite() && *v >= MIN_SEMI_AXIS);
    match section_size::measure_semi_axes(field, y, plateau, background, reach, 64) {
        Some(s) if measurable(&s) => y.semi_axes = s,
        Some(s) => log::warn!(
            "{kind} yarn {id}: half-level section {:.2} x {:.2} is not a section, keeping the mode's semi-axes",
            s[0],
            s[1]
        ),
        None => log::warn!("{kind} yarn {id}: section not measurable, keeping the mode's semi-axes"),
    }
    match section_fit::fit_section(sections.cell, sections.erased, y, y.semi_axes, plateau, background, 64) {
        Some((s, sigma)) if measurable(&s) => {
            log::info!(
                "{kind} yarn {id}: section {:.2} x {:.2} (half-level {:.2} x {:.2}, blur σ {sigma:.2})",
                s[0],
                s[1],
                y.semi_axes[0],
                y.semi_axes[1]
            );
            // The half-level width is a lower bound: a convex section lies inside the tangent
            // half-plane at the end of its major axis, so the blurred level there is at most the
            // half level and the crossing falls inside. A fitted width below it traded the width
            // for the blur (the two are not well separated where much of the surround is left
            // out); the crossing is kept then.
            y.semi_axes = [s[0].max(y.semi_axes[0]), s[1]];
            Some(sigma)
        }
        _ => {
            log::warn!("{kind} yarn {id}: the blurred-section fit failed, keeping the half-level section");
            None
        }
    }
}

/// The mode whose best candidates correlate most: semi-axes scanned over a grid.
fn choose_mode<F: Field>(
    field: &F,
    lattice: &crate::lattice::Lattice,
    plane: &template_match::SlicePlane,
    half: [usize; 2],
    d: Vector3<f64>,
    options: &SegmentOptions,
) -> [f64; 2] {
    let mut best = ([4.0, 2.0], f64::NEG_INFINITY);
    let mut a: f64 = 2.0;
    while a <= 12.0 {
        let mut b = 1.0;
        while b <= a.min(5.0) {
            let mode = EllipticalMode::new([a, b], options.mode_margin);
            let tracker = SliceTracker {
                field,
                lattice,
                mode: &mode,
                eu: plane.eu,
                ev: plane.ev,
                d,
                options: options.track.clone(),
            };
            let seeds = tracker.seeds(plane.centre, half, -1.0);
            let top: Vec<f64> = seeds.iter().take(3).map(|s| s.1).collect();
            let score = top.iter().sum::<f64>() / top.len().max(1) as f64;
            if score > best.1 {
                best = ([a, b], score);
            }
            b += 0.5;
        }
        a += 1.0;
    }
    best.0
}

/// True when the components of `p` have no common divisor.
fn is_primitive(p: [i32; 3]) -> bool {
    fn gcd(a: u32, b: u32) -> u32 {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }
    let q = p.map(|v| v.unsigned_abs());
    gcd(gcd(q[0], q[1]), q[2]) == 1
}

/// The background and yarn grey levels of the cell: the medians of the two classes of Otsu's
/// threshold on a 256-bin histogram ([`crate::volume::otsu`]).
pub fn two_levels(data: &Array3<f32>) -> (f64, f64) {
    let v: Vec<f32> = data.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    let (background, plateau, _) = class_levels(&v);
    (background, plateau)
}

/// `(background, yarn level, threshold)` of finite `values`: Otsu's threshold on a 256-bin
/// histogram and the medians of the two classes; `(lo, lo + 1, lo)` when all values are equal.
pub fn class_levels(values: &[f32]) -> (f64, f64, f32) {
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    if hi <= lo {
        return (lo as f64, lo as f64 + 1.0, lo);
    }
    let bins = 256usize;
    let width = (hi - lo) as f64 / bins as f64;
    let mut hist = vec![0f64; bins];
    for &x in values {
        hist[(((x - lo) as f64 / width) as usize).min(bins - 1)] += 1.0;
    }
    let cut = crate::volume::otsu::otsu_cut(&hist);
    let threshold = lo + (cut as f64 * width) as f32;
    let med = |mut c: Vec<f32>| -> f64 {
        if c.is_empty() {
            return threshold as f64;
        }
        let k = c.len() / 2;
        let (_, x, _) = c.select_nth_unstable_by(k, f32::total_cmp);
        *x as f64
    };
    let below: Vec<f32> = values.iter().copied().filter(|&x| x < threshold).collect();
    let above: Vec<f32> = values.iter().copied().filter(|&x| x >= threshold).collect();
    (med(below), med(above), threshold)
}

/// The `q`-quantile of the cell's values (nearest rank).
pub fn percentile(data: &Array3<f32>, q: f64) -> f64 {
    let mut v: Vec<f32> = data.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    *x as f64
}
