//! The Gauss–Newton loop allocates nothing: every iteration of a stage reuses the buffers of its
//! `GnWorkspace` (right-hand-side pass, per-task row buffers, step, trial fields, solve).
//!
//! A counting global allocator (this test binary's own, so that no other test runs beside it)
//! records the bytes and blocks allocated between two calls of the stage's progress callback,
//! which come once per iteration: after the first iteration, none.

use std::alloc::{GlobalAlloc, Layout, System as SystemAlloc};
use std::sync::atomic::{AtomicU64, Ordering};

mod common;

use common::texture::{make_pair, Texture};
use weavemap::dvc::gauss_newton::{run_stage, GnWorkspace, IterationRecord, StageOptions, System};
use weavemap::dvc::{DvcImages, NodalFields};
use weavemap::mesh::StructuredTetMesh;

struct Counting;

static BLOCKS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

// SAFETY: every call is forwarded to the system allocator unchanged; only counters are added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        BLOCKS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        SystemAlloc.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        SystemAlloc.dealloc(ptr, layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        BLOCKS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        SystemAlloc.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        BLOCKS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(new_size as u64, Ordering::Relaxed);
        SystemAlloc.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counters() -> (u64, u64) {
    (BLOCKS.load(Ordering::SeqCst), BYTES.load(Ordering::SeqCst))
}

#[test]
fn gauss_newton_iterations_allocate_nothing() {
    // The patch tests' texture and its copy under a known translation.
    let shape = [48, 40, 44];
    let shift = [1.3, -0.7, 0.4];
    let tex = Texture::new(7, 60, 5.0, 16.0, 100.0, 20.0);
    let pair = make_pair(shape, &tex, &|_| shift, &|_| 0.0, &|_| 0.0, 0.0, 1);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    // 5 voxels from the borders, so that every sampling point x + u lies inside g.
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [10.0; 3]).unwrap();
    let sys = System::new(&images, &mesh).unwrap();
    let mut ws = GnWorkspace::new(&sys).unwrap();
    let p0 = NodalFields::translation(mesh.n_nodes(), [0.0; 3]).to_unknowns();
    // Full steps and a tolerance never reached, so that the stage runs all its iterations.
    let opts = StageOptions { max_iterations: 8, tolerance: 1e-12, backtracks: 0, patience: 100, ..Default::default() };
    let w = sys.weights(40.0, 40.0);
    // A first stage sizes the workspace; its buffers are then those of every later stage.
    let mut log = Vec::new();
    run_stage(&images, &sys, &w, &p0, 0, 40.0, &opts, &mut ws, &mut log, &mut |_| {}).unwrap();
    let before = ws.buffers();
    // Within an iteration (callback to callback): the blocks and bytes allocated.
    let mut steps: Vec<(u64, u64)> = Vec::with_capacity(64);
    let mut last = counters();
    let r = run_stage(&images, &sys, &w, &p0, 1, 40.0, &opts, &mut ws, &mut log, &mut |rec: &IterationRecord| {
        let now = counters();
        if rec.update_norm.is_some() && steps.len() < steps.capacity() {
            steps.push((now.0 - last.0, now.1 - last.1));
        }
        last = counters();
    })
    .unwrap();
    assert!(r.stopped.is_none());
    assert!(steps.len() >= 6, "{} iterations", steps.len());
    // The first interval includes the stage's set-up (factorisation); every later one is an
    // iteration: the right-hand side at the new iterate, its solve and the step.
    for (i, &(blocks, bytes)) in steps.iter().enumerate().skip(1) {
        assert_eq!((blocks, bytes), (0, 0), "iteration {i} allocated {blocks} blocks, {bytes} bytes");
    }
    assert_eq!(ws.buffers(), before, "a buffer of the workspace was reallocated");
    // The iteration does what it should: it recovers the translation.
    let u = NodalFields::from_unknowns(&r.best);
    let e2: f64 = u.u.iter().map(|v| (0..3).map(|a| (v[a] - shift[a]).powi(2)).sum::<f64>()).sum();
    let rms = (e2 / u.u.len() as f64).sqrt();
    assert!(rms < 0.01, "nodal RMS error {rms}");
}
