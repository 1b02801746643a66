//! Transport against the generator's truth: its cell yarns carried by its own displacement must be
//! its real-volume yarns (the chaining, ids and convention), and the labels its labels.

#[path = "common/transport_truth.rs"]
mod transport_truth;

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::Vector3;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig, Truth};
use weavemap::transport::{self, label_volume, whole_yarns, Region, SectionScale, ShrinkProfile};

use transport_truth::{cell_model_of, distances, matched_dice, polyline_length, same_copy};

#[test]
fn generator_yarns_carried_by_the_true_displacement_are_its_real_yarns() {
    let cfg = SynthConfig::preset(Preset::Demo);
    let model = Model::new(&cfg).unwrap();
    let truth = Truth::new(&model);
    let cell = cell_model_of(&truth);
    let weave = transport::weave_of(&cell).unwrap();
    let field = |x: &Vector3<f64>| truth.u(x);
    let region = Region { shape: cfg.shape };
    let t0 = Instant::now();
    let yarns = whole_yarns(&cell, &weave, &field, &region, model.reach);
    eprintln!("{} whole yarns in {:.2} s", yarns.len(), t0.elapsed().as_secs_f64());
    // Ids are 1, 2, … in order, warps first.
    assert!(yarns.iter().enumerate().all(|(i, y)| y.id == i as u32 + 1));
    let first_weft = yarns.iter().position(|y| y.kind == weavemap::yarns::YarnKind::Weft).unwrap();
    assert!(yarns[first_weft..].iter().all(|y| y.kind == weavemap::yarns::YarnKind::Weft));
    let mut matches: HashMap<u16, u16> = HashMap::new();
    let (mut sum2, mut n) = (0.0, 0usize);
    for line in &truth.yarns {
        let copy = &truth.copies[line.yarn_id as usize - 1];
        assert_eq!(copy.id as u32, line.yarn_id);
        let period = truth.cell_yarns[copy.cell_yarn as usize].period;
        let found: Vec<_> = yarns
            .iter()
            .filter(|y| y.cell_yarn == copy.cell_yarn && same_copy(y.offset, copy.translation, period))
            .collect();
        assert_eq!(found.len(), 1, "truth yarn {} is {} transported yarns", line.yarn_id, found.len());
        let y = found[0];
        assert!(matches.insert(copy.id, y.id as u16).is_none());
        let d = distances(line, y);
        let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
        assert!(rms < 0.05, "truth yarn {}: RMS {rms:.4} voxel from transported yarn {}", line.yarn_id, y.id);
        sum2 += d.iter().map(|v| v * v).sum::<f64>();
        n += d.len();
        let (lt, ly) = (polyline_length(&line.points), y.length());
        assert!(ly >= 0.95 * lt, "truth yarn {} is {lt:.1} voxels long, transported {ly:.1}", line.yarn_id);
    }
    let rms = (sum2 / n as f64).sqrt();
    eprintln!("{} truth yarns, each one transported yarn; centreline RMS {rms:.4} voxel", truth.yarns.len());
    // Every transported yarn with a piece is a truth yarn.
    let with_pieces = yarns.iter().filter(|y| !y.pieces.is_empty()).count();
    assert_eq!(with_pieces, truth.yarns.len());

    let t0 = Instant::now();
    let none = vec![ShrinkProfile::none(); cell.yarns.len()];
    let scales: Vec<&dyn SectionScale> = none.iter().map(|p| p as &dyn SectionScale).collect();
    let labels = label_volume(&weave, &yarns, &field, &region, &scales).unwrap();
    eprintln!("labels in {:.2} s", t0.elapsed().as_secs_f64());
    assert_eq!(labels.not_converged, 0);
    assert_eq!(labels.unassigned, 0);
    // Surface-only yarns are truth copies as well.
    for y in yarns.iter().filter(|y| y.pieces.is_empty()) {
        let c = truth.copies.iter().find(|c| {
            c.cell_yarn == y.cell_yarn
                && same_copy(y.offset, c.translation, truth.cell_yarns[c.cell_yarn as usize].period)
        });
        let c = c.unwrap_or_else(|| panic!("transported yarn {} is no truth copy", y.id));
        matches.insert(c.id, y.id as u16);
    }
    let real = model.render(&RenderOptions::real()).unwrap();
    let dice = matched_dice(&real.labels.data, &labels.labels, &matches);
    eprintln!("label Dice over matched yarns {dice:.4}");
    assert!(dice > 0.99, "Dice {dice}");
}

#[test]
fn labels_by_slabs_of_any_depth_are_the_whole_volume_labels() {
    let cfg = SynthConfig::preset(Preset::Demo);
    let model = Model::new(&cfg).unwrap();
    let truth = Truth::new(&model);
    let cell = cell_model_of(&truth);
    let weave = transport::weave_of(&cell).unwrap();
    let field = |x: &Vector3<f64>| truth.u(x);
    // A thin region keeps the test short; 23 planes is no multiple of the slab depths below.
    let region = Region { shape: [cfg.shape[0], cfg.shape[1], 23] };
    let yarns = whole_yarns(&cell, &weave, &field, &region, model.reach);
    let none = vec![ShrinkProfile::none(); cell.yarns.len()];
    let scales: Vec<&dyn SectionScale> = none.iter().map(|p| p as &dyn SectionScale).collect();
    let whole = label_volume(&weave, &yarns, &field, &region, &scales).unwrap();
    assert!(whole.labelled > 0, "no yarn voxel in the region");
    assert_eq!(whole.labelled as usize, whole.labels.iter().filter(|&&l| l > 0).count());
    for depth in [1, 5, 64] {
        let mut planes = Vec::new();
        let mut next = 0;
        let counts = transport::label_slabs(&weave, &yarns, &field, &region, &scales, depth, &mut |z, slab| {
            assert_eq!(z.start, next, "slabs out of order");
            assert_eq!(slab.dim().0, z.len());
            next = z.end;
            planes.extend(slab.iter().copied());
            Ok(())
        })
        .unwrap();
        assert_eq!(next, 23);
        assert_eq!(planes.as_slice(), whole.labels.as_slice().unwrap(), "slab depth {depth}");
        assert_eq!(counts, whole.counts, "slab depth {depth}");
    }
    assert!(transport::label_slabs(&weave, &yarns, &field, &region, &scales, 0, &mut |_, _| Ok(())).is_err());
}
