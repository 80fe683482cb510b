//! Re-solving the design off the control thread (`controller.delay = "measured"`).
//!
//! B0, P_z and b_z depend on τ (eqs. 10, 12, 15, 16): when the measured delay leaves the
//! tolerance, the design is solved again, a Riccati solve and its allocations that have no place
//! on a 1 kHz loop. A [`Redesigner`] owns a worker thread that solves the designs the loop asks
//! for and leaves each one boxed in a [`SwapSlot`]; the loop, at its cycle boundary, takes a
//! ready design without waiting ([`SwapSlot::try_take`] only tries the lock), swaps it into the
//! controller by pointer ([`Controller::install_design`]) and hands the replaced one back for
//! the worker to free. Nothing on the loop's side blocks or allocates: the request is an atomic
//! store and an unpark.
//!
//! The worker is started before the controller's real-time scheduling is applied (which is per
//! thread), so it runs at the default policy and never competes with the loop at its priority.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::thread::{JoinHandle, Thread};
use std::time::Duration;
use twip_controller::{Controller, Design, DesignParams};

/// A one-place exchange of boxed values between a worker and a real-time loop: the worker
/// offers, the loop takes and hands back what it replaced. The loop's calls only try the lock.
#[derive(Debug)]
pub struct SwapSlot<T> {
    inner: Mutex<Exchange<T>>,
}

#[derive(Debug)]
struct Exchange<T> {
    ready: Option<Box<T>>,
    retired: Option<Box<T>>,
}

impl<T> Default for SwapSlot<T> {
    fn default() -> Self {
        Self {
            inner: Mutex::new(Exchange {
                ready: None,
                retired: None,
            }),
        }
    }
}

impl<T> SwapSlot<T> {
    /// An empty slot.
    pub fn new() -> Self {
        Self::default()
    }

    /// Worker: offers `value` to the loop; returns an older offer the loop did not take yet
    /// (superseded, for the worker to drop). May wait for the lock.
    pub fn offer(&self, value: Box<T>) -> Option<Box<T>> {
        self.lock().ready.replace(value)
    }

    /// Worker: a value the loop handed back, to free.
    pub fn take_retired(&self) -> Option<Box<T>> {
        self.lock().retired.take()
    }

    /// Loop: the offered value, if one is ready and the slot is free this instant. Never waits.
    pub fn try_take(&self) -> Option<Box<T>> {
        self.try_lock()?.ready.take()
    }

    /// Loop: hands back a value it replaced; gives it back when the slot is busy this instant or
    /// still holds an earlier one (try again next cycle). Never waits.
    pub fn try_retire(&self, value: Box<T>) -> Result<(), Box<T>> {
        match self.try_lock() {
            Some(mut exchange) if exchange.retired.is_none() => {
                exchange.retired = Some(value);
                Ok(())
            }
            _ => Err(value),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Exchange<T>> {
        self.inner.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn try_lock(&self) -> Option<MutexGuard<'_, Exchange<T>>> {
        match self.inner.try_lock() {
            Ok(guard) => Some(guard),
            Err(TryLockError::Poisoned(poisoned)) => Some(poisoned.into_inner()),
            Err(TryLockError::WouldBlock) => None,
        }
    }
}

/// No request pending (a NaN bit pattern; requested delays are finite).
const NO_REQUEST: u64 = u64::MAX;

struct Shared {
    slot: SwapSlot<Design>,
    /// The delay to solve for next, as f64 bits.
    request: AtomicU64,
    stop: AtomicBool,
    /// Designs solved so far.
    solved: AtomicU64,
}

/// The worker that re-solves the design for a measured delay, and the loop's side of it.
pub struct Redesigner {
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
    thread: Thread,
    /// A replaced design the slot could not take back yet.
    retiring: Option<Box<Design>>,
}

impl Redesigner {
    /// Starts the worker; its designs are `base` with the delay asked for.
    pub fn spawn(base: DesignParams) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            slot: SwapSlot::new(),
            request: AtomicU64::new(NO_REQUEST),
            stop: AtomicBool::new(false),
            solved: AtomicU64::new(0),
        });
        let theirs = Arc::clone(&shared);
        let worker = std::thread::Builder::new()
            .name("redesign".into())
            .spawn(move || work(&theirs, base))?;
        Ok(Self {
            thread: worker.thread().clone(),
            worker: Some(worker),
            shared,
            retiring: None,
        })
    }

    /// On the control thread, between two steps: swaps in a design the worker finished (true
    /// when one was installed), hands back the one it replaced, and passes on the controller's
    /// request for the next. Never blocks, never allocates.
    pub fn at_cycle_boundary(&mut self, controller: &mut Controller) -> bool {
        if let Some(old) = self.retiring.take() {
            self.retiring = self.shared.slot.try_retire(old).err();
        }
        let installed = match self.shared.slot.try_take() {
            Some(design) => {
                let old = controller.install_design(design);
                match self.retiring {
                    None => self.retiring = self.shared.slot.try_retire(old).err(),
                    // Two swaps before the worker freed the first: this one is freed here (a
                    // deallocation, never an allocation).
                    Some(_) => drop(old),
                }
                true
            }
            None => false,
        };
        if let Some(delay_s) = controller.redesign_wanted() {
            self.request(delay_s);
        }
        installed
    }

    /// Asks the worker for a design at `delay_s` (replacing a request it has not started).
    pub fn request(&self, delay_s: f64) {
        self.shared.request.store(delay_s.to_bits(), Ordering::Release);
        self.thread.unpark();
    }

    /// Designs the worker solved so far.
    pub fn solved(&self) -> u64 {
        self.shared.solved.load(Ordering::Acquire)
    }
}

impl Drop for Redesigner {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.thread.unpark();
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

/// The worker: frees handed-back designs, solves the newest request, sleeps until the next.
fn work(shared: &Shared, base: DesignParams) {
    while !shared.stop.load(Ordering::Acquire) {
        drop(shared.slot.take_retired());
        let bits = shared.request.swap(NO_REQUEST, Ordering::AcqRel);
        if bits == NO_REQUEST {
            std::thread::park_timeout(Duration::from_millis(100));
            continue;
        }
        let delay_s = f64::from_bits(bits);
        match Design::new(DesignParams { delay_s, ..base }) {
            Ok(design) => {
                drop(shared.slot.offer(Box::new(design)));
                shared.solved.fetch_add(1, Ordering::AcqRel);
                tracing::info!(
                    "controller: design re-solved for the measured delay τ = {:.3} ms",
                    delay_s * 1e3
                );
            }
            Err(e) => tracing::warn!(
                "controller: no design for the measured delay τ = {:.3} ms ({e}); the design in use stays",
                delay_s * 1e3
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twip_controller::{LawOptions, MeasuredDelayOptions, Measurement, SwitchingLaw};

    #[test]
    fn the_slot_never_waits_on_the_loop_side() {
        let slot = SwapSlot::new();
        assert!(slot.try_take().is_none());
        assert!(slot.offer(Box::new(1)).is_none());
        assert_eq!(slot.offer(Box::new(2)).map(|b| *b), Some(1), "a newer offer supersedes");
        {
            // The worker holds the lock: the loop's calls return at once, taking nothing.
            let _held = slot.lock();
            assert!(slot.try_take().is_none());
            assert_eq!(slot.try_retire(Box::new(7)).map_err(|b| *b), Err(7));
        }
        assert_eq!(slot.try_take().map(|b| *b), Some(2));
        assert!(slot.try_take().is_none(), "taken once");
        assert!(slot.try_retire(Box::new(1)).is_ok());
        assert_eq!(
            slot.try_retire(Box::new(3)).map_err(|b| *b),
            Err(3),
            "one handed back at a time"
        );
        assert_eq!(slot.take_retired().map(|b| *b), Some(1));
    }

    fn controller() -> Controller {
        let design = Design::new(DesignParams::paper()).unwrap_or_else(|e| panic!("{e}"));
        let options = LawOptions {
            switching: true,
            switching_law: SwitchingLaw::Sign,
            torque_slew_limit_nm_per_s: 0.0,
            predictor: true,
            torque_limit_nm: 100.0,
            period_ns: 1_000_000,
            max_measurement_age_ns: 1_000_000,
        };
        Controller::new(design, options, 0).with_measured_delay(MeasuredDelayOptions {
            window: 11,
            redesign_tolerance_s: 0.001,
            max_delay_ns: 100_000_000,
        })
    }

    /// The worker solves the design the estimate asks for; the controller keeps the old one
    /// through every step until a cycle boundary takes the new one, which then holds for the
    /// whole next step.
    #[test]
    fn a_new_design_is_swapped_in_at_a_cycle_boundary_only() {
        let mut c = controller();
        let mut redesigner = Redesigner::spawn(DesignParams::paper()).unwrap_or_else(|e| panic!("{e}"));
        let step = |c: &mut Controller, k: u64| {
            let now = k * 1_000_000;
            // The plant reports 20 ms: the command stamped 20 ms ago acted now.
            if k >= 20 {
                c.observe_acting(now - 20_000_000, now);
            }
            let before = c.design().params.delay_s;
            let out = c.step(
                &Measurement {
                    sampled_ns: now,
                    state: [0.001, 0.0, 0.0, 0.0],
                },
                now,
            );
            assert_eq!(c.design().params.delay_s, before, "a step never changes the design");
            out
        };
        let mut installed_at = None;
        for k in 0..5_000u64 {
            let before = c.design().params.delay_s;
            let installed = redesigner.at_cycle_boundary(&mut c);
            if installed {
                installed_at.get_or_insert(k);
                assert_ne!(c.design().params.delay_s, before);
            } else {
                assert_eq!(c.design().params.delay_s, before, "no swap without a ready design");
            }
            step(&mut c, k);
            if installed_at.is_some() && k > 20 + 50 {
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        assert!(installed_at.is_some(), "the worker's design was never installed");
        assert_eq!(c.delay_ns(), 20_000_000, "the predictor bridges the measured 20 ms");
        assert_eq!(c.design().params.delay_s, 0.02, "the design follows the estimate");
        assert_eq!(c.designs_installed(), 1);
        assert_eq!(redesigner.solved(), 1);
        assert!(c.redesign_wanted().is_none(), "within the tolerance now");
    }
}
