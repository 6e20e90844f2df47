//! Allocations of the thread-parameter fits in steady state, counted by a global allocator
//! that counts every allocation of this test binary: the walls of twin frames measured by the
//! reference pipeline, then their sections fitted (`fit_section`) and combined
//! (`combine_sections`) again and again with one caller-owned scratch per section.
//! One test only, so no other test's allocations fall into the counted window.

mod alloc_support;

use alloc_support::allocations;
use threadgauge::thread::params::{
    combine_sections, fit_section, SectionParams, SectionScratch, ThreadNominal,
};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

/// One frame's four walls as the pipeline forms them: (z, distance from the probe axis along
/// the wall's mean azimuth), from the pipeline's 3D profiles.
type Walls = [Vec<[f64; 2]>; 4];

/// Renders `n` reference-rig frames of an API 10-round box and measures them; the walls of each.
fn twin_walls(n: u64) -> (Vec<Walls>, ThreadNominal) {
    let rig = threadgauge::optics::reference_rig().expect("the built-in reference rig");
    let form = ThreadForm::Api10Rd;
    let thread = InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
        .expect("reference thread");
    let sim = threadgauge::sim::Simulator::new(
        &rig,
        thread,
        threadgauge::sim::SimOptions {
            rotate_deg_per_frame: 5.0,
            ..Default::default()
        },
    )
    .expect("simulator");
    let calib = threadgauge::optics::true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(form.spec());
    let mut pipeline = Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default())
        .expect("pipeline for the reference rig");
    let mut out = Vec::new();
    for seq in 0..n {
        let image = sim.render_frame(seq, true).0;
        let res = pipeline
            .measure_frame(&image)
            .expect("measure a twin frame");
        assert!(res.params.is_some(), "frame {seq}: {:?}", res.failures);
        let walls: Walls = std::array::from_fn(|face| {
            let prof = pipeline.profile(face as u8);
            let (sx, sy) = prof
                .iter()
                .fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
            let (s, c) = sy.atan2(sx).sin_cos();
            prof.iter().map(|p| [p[2], p[0] * c + p[1] * s]).collect()
        });
        out.push(walls);
    }
    (out, nominal)
}

/// Fits the frame's two sections (faces 0-2 and 1-3) and combines them; the pitch.
fn fit_frame(walls: &Walls, nominal: &ThreadNominal, scratch: &mut [SectionScratch; 2]) -> f64 {
    let [s0, s1] = scratch;
    let a: SectionParams =
        fit_section([0, 2], &walls[0], &walls[2], nominal, s0).expect("section 0-2");
    let b: SectionParams =
        fit_section([1, 3], &walls[1], &walls[3], nominal, s1).expect("section 1-3");
    combine_sections(&[&a, &b], nominal)
        .expect("combined")
        .pitch_mm
}

#[test]
fn section_fits_allocate_nothing_after_the_first_frame() {
    let (frames, nominal) = twin_walls(3);
    let sizes: Vec<[usize; 4]> = frames
        .iter()
        .map(|w| std::array::from_fn(|k| w[k].len()))
        .collect();
    println!("wall points per frame: {sizes:?}");

    // Scratch that has seen no wall: the first frame grows it, the rest of the first pass may
    // grow it further (a longer wall); every later pass allocates nothing.
    let mut scratch: [SectionScratch; 2] = Default::default();
    let mut first_pass = Vec::new();
    let mut pitches = Vec::new();
    for walls in &frames {
        let before = allocations();
        pitches.push(fit_frame(walls, &nominal, &mut scratch));
        first_pass.push(allocations() - before);
    }
    let before = allocations();
    for _ in 0..3 {
        for (walls, p) in frames.iter().zip(&pitches) {
            let again = fit_frame(walls, &nominal, &mut scratch);
            assert_eq!(again, *p, "the same walls fit to the same pitch");
        }
    }
    let later = allocations() - before;
    println!(
        "allocations per frame, first pass (empty scratch): {first_pass:?}; then {later} over {} frames",
        3 * frames.len()
    );
    assert!(
        first_pass[0] > 0,
        "the counter counts (the first frame sizes the scratch)"
    );
    assert_eq!(
        later, 0,
        "section fits and their combination allocate in steady state"
    );

    // Scratch sized up front for the largest wall: not even the first frame allocates.
    let largest = sizes.iter().flatten().copied().max().unwrap_or(0);
    let mut sized = [
        SectionScratch::with_capacity(largest),
        SectionScratch::with_capacity(largest),
    ];
    let before = allocations();
    for (walls, p) in frames.iter().zip(&pitches) {
        assert_eq!(fit_frame(walls, &nominal, &mut sized), *p);
    }
    let sized_allocs = allocations() - before;
    assert_eq!(
        sized_allocs, 0,
        "fits with scratch sized for {largest} points allocated"
    );
}
