//! The step functions never allocate: counted by a global allocator around the hot loops.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use twip_controller::{Controller, Design, DesignParams, LawOptions, MeasuredDelayOptions, Measurement, SwitchingLaw};
use twip_plant::{DelayVariation, Jitter, Plant, PlantConfig};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Only the test's own thread counts: the harness allocates on its threads meanwhile.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// Every allocation of this thread, counted always (tests read differences of it).
    static THREAD_ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    THREAD_ALLOCATIONS.with(|n| n.set(n.get() + 1));
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator unchanged and only counts calls.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn controller_and_plant_steps_do_not_allocate() {
    let design = Design::new(DesignParams::paper()).unwrap();
    let mut controller = Controller::new(design, options(1_000_000), 0);
    let mut plant = Plant::new(PlantConfig::paper(), 0);
    // Warm up: the predictor's exponential cache fills on the first steps.
    let step = |k: u64, plant: &mut Plant, controller: &mut Controller| {
        let now = k * 1_000_000;
        let out = controller.step(
            &Measurement {
                sampled_ns: now,
                state: plant.state(),
            },
            now,
        );
        plant.command(now, out.torque_nm);
        for _ in 0..10 {
            plant.advance();
        }
    };
    for k in 0..50 {
        step(k, &mut plant, &mut controller);
    }
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 50..3_050 {
        step(k, &mut plant, &mut controller);
    }
    let allocated = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert!(plant.fall().is_none());
    assert_eq!(allocated, 0, "{allocated} allocations in 3000 control periods");
    COUNTING.with(|c| c.set(false));
    assert_eq!(jittered_steps_allocations(), 0, "allocations with stamps off the grid");
    COUNTING.with(|c| c.set(true));
    // The counter does see allocations.
    let boxed = std::hint::black_box(Box::new(1.0_f64));
    COUNTING.with(|c| c.set(false));
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > before, "{boxed}");
}

/// Allocations in 3000 steps at 10 kHz with τ = 50 ms (chunks close and are built every few
/// steps), commands stamped off the grid and the measurement sometimes not renewed.
fn jittered_steps_allocations() -> usize {
    let mut params = DesignParams::paper();
    params.delay_s = 0.05;
    let design = match Design::new(params) {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    };
    let period = 100_000;
    let mut controller = Controller::new(design, options(period), 0);
    let mut step = |k: u64| {
        let sampled_ns = k / 3 * 3 * period;
        let now = k * period + (k * 7_919) % 40_000;
        let state = [0.01 * (k as f64 * 1e-3).sin(), 0.0, 0.0, 0.0];
        std::hint::black_box(controller.step(&Measurement { sampled_ns, state }, now));
    };
    for k in 0..1_000 {
        step(k);
    }
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 1_000..4_000 {
        step(k);
    }
    let allocated = ALLOCATIONS.load(Ordering::Relaxed) - before;
    COUNTING.with(|c| c.set(false));
    allocated
}

/// A plant whose delay jitters (exponential, the order clamp binding often) and drifts
/// allocates nothing per command or step: the generator is a plain u64, the queue pre-sized.
#[test]
fn a_varying_delay_does_not_allocate() {
    let delay = DelayVariation {
        jitter: Jitter::Exponential,
        jitter_ns: 2e6,
        seed: 5,
        drift_s_per_s: 0.001,
    };
    let mut plant = Plant::new(
        PlantConfig {
            delay,
            ..PlantConfig::paper()
        },
        0,
    );
    let step = |k: u64, plant: &mut Plant| {
        plant.command(k * 1_000_000, 0.1 * (k as f64 * 0.01).sin());
        for _ in 0..10 {
            plant.advance();
        }
        while plant.pop_started().is_some() {}
    };
    for k in 0..100 {
        step(k, &mut plant);
    }
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 100..3_100 {
        step(k, &mut plant);
    }
    let allocated = ALLOCATIONS.load(Ordering::Relaxed) - before;
    COUNTING.with(|c| c.set(false));
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in 3000 commands under a varying delay"
    );
}

/// `controller.delay = "measured"` on the loop's side: the plant's reports, the estimate, the
/// predictor bridging it, and the re-design through the worker thread (request, swap at the
/// cycle boundary, the old design handed back) allocate nothing on the control thread. The
/// worker's own thread allocates (a Riccati solve); only this thread is counted.
#[test]
fn the_measured_delay_loop_side_does_not_allocate() {
    let design = Design::new(DesignParams::paper()).unwrap();
    let mut controller = Controller::new(design, options(1_000_000), 0).with_measured_delay(MeasuredDelayOptions {
        window: 101,
        redesign_tolerance_s: 0.001,
        max_delay_ns: 1_000_000_000,
    });
    let mut redesigner = twip_controller_service::redesign::Redesigner::spawn(DesignParams::paper()).unwrap();
    // The plant's delay ramps from 10 ms by 0.01 s/s: a re-design every 100 ms of run.
    let mut plant = Plant::new(
        PlantConfig {
            delay: DelayVariation {
                drift_s_per_s: 0.01,
                ..DelayVariation::default()
            },
            ..PlantConfig::paper()
        },
        0,
    );
    let mut acting = None;
    let mut installed = 0;
    let mut step = |k: u64, plant: &mut Plant, controller: &mut Controller, redesigner: &mut _| {
        let now = k * 1_000_000;
        if let Some((issued, since)) = acting {
            controller.observe_acting(issued, since);
        }
        let r: &mut twip_controller_service::redesign::Redesigner = redesigner;
        installed += usize::from(r.at_cycle_boundary(controller));
        let out = controller.step(
            &Measurement {
                sampled_ns: now,
                state: plant.state(),
            },
            now,
        );
        plant.command(now, out.torque_nm);
        for _ in 0..10 {
            let report = plant.advance();
            if let (Some(i), Some(s)) = (report.acting_issued_ns, report.acting_since_ns) {
                acting = Some((i, s));
            }
        }
        std::thread::yield_now();
    };
    for k in 0..200 {
        step(k, &mut plant, &mut controller, &mut redesigner);
    }
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 200..3_200 {
        step(k, &mut plant, &mut controller, &mut redesigner);
    }
    let allocated = ALLOCATIONS.load(Ordering::Relaxed) - before;
    COUNTING.with(|c| c.set(false));
    assert!(plant.fall().is_none());
    assert!(
        controller.designs_installed() >= 10,
        "{} designs swapped in",
        controller.designs_installed()
    );
    assert_eq!(allocated, 0, "{allocated} allocations on the loop side in 3000 periods");
}

/// The paper's law at `period_ns`, predictor on, measurements up to 1 ms old.
fn options(period_ns: u64) -> LawOptions {
    LawOptions {
        switching: true,
        switching_law: SwitchingLaw::Sign,
        torque_slew_limit_nm_per_s: 0.0,
        predictor: true,
        torque_limit_nm: 100.0,
        period_ns,
        max_measurement_age_ns: 1_000_000,
    }
}

/// Allocations `op` makes on this thread (other tests' threads do not count).
fn allocations_of<R>(op: impl FnOnce() -> R) -> (usize, R) {
    let before = THREAD_ALLOCATIONS.with(Cell::get);
    let result = op();
    (THREAD_ALLOCATIONS.with(Cell::get) - before, result)
}

#[test]
fn run_metrics_allocates_per_run_not_per_step() {
    // The same scenario over 0.2 s and 2 s (200 and 2000 control steps): the allocations are the
    // run's setup (design, buffers), the same count whatever the length.
    let scenario =
        |duration: &str| match twip_config::Scenario::paper().with_overrides(&[format!("rig.duration_s={duration}")]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
    let (short, long) = (scenario("0.2"), scenario("2"));
    let _ = twip_lockstep::sim::run_metrics(&short); // warm-up: lazily initialized statics
    let (a_short, r_short) = allocations_of(|| twip_lockstep::sim::run_metrics(&short));
    let (a_long, r_long) = allocations_of(|| twip_lockstep::sim::run_metrics(&long));
    let steps = |r: Result<twip_lockstep::sim::SimSummary, _>| r.map(|s| s.steps).unwrap_or(0);
    assert_eq!((steps(r_short), steps(r_long)), (200, 2000));
    assert_eq!(a_short, a_long, "allocations grow with the run's length");
    // sim::run keeps rows, so it does allocate by length: the counter would see a per-step push.
    let (a_rows, _) = allocations_of(|| twip_lockstep::sim::run(&long));
    assert!(a_rows > a_long, "{a_rows} vs {a_long}");
}
