//! The fit's model of the recording: multiple shooting against the rig's own plant.
//!
//! The samples are cut into consecutive segments; each segment restarts a
//! [`Plant`](twip_plant::Plant) at its first sample ([`Plant::resume`]: ω(t) and a push at
//! their absolute time) from a state the fit owns (the recorded one plus a correction, so noise
//! on the recorded state does not bias the parameters), replays the recorded commands through
//! the candidate delay τ, and compares the simulated states with the recorded ones at every
//! sample. The residual of channel i is divided by the recorded channel's spread, so φ, φ̇, x
//! and ẋ weigh alike.

use crate::keys::{ParamKey, PlantValues};
use crate::trace::{TracedCommand, TracedState};
use std::ops::Range;
use twip_plant::{DelayVariation, Disturbance, Plant, PlantConfig};
use twip_shared_types::{TimeNs, seconds_to_ns};

/// The finite-difference step of a segment's initial state, in units of the channel's spread.
pub(crate) const LOCAL_STEP: f64 = 1e-6;

/// The recording cut into shooting segments, and the plant they run on.
pub(crate) struct Shooting<'a> {
    states: &'a [TracedState],
    commands: &'a [TracedCommand],
    motion_start_ns: TimeNs,
    /// The run's plant: everything the fit does not estimate (mode, step, limit, ω(t), push).
    base: PlantConfig,
    /// The run's values of every key (the fit's reference point).
    pub run: PlantValues,
    /// Sample ranges, consecutive, covering `states[..segments.last().end]`.
    pub segments: Vec<Range<usize>>,
    /// The spread of each recorded channel (the residuals' unit).
    pub scale: [f64; 4],
    /// The keys the fit moves, in the order of θ.
    pub free: Vec<ParamKey>,
}

/// A segment's initial-state corrections, in units of [`Shooting::scale`].
pub(crate) type Local = [f64; 4];

impl<'a> Shooting<'a> {
    /// The segments of `segment_len` samples of `states` (a shorter rest is dropped).
    pub fn new(
        states: &'a [TracedState],
        commands: &'a [TracedCommand],
        motion_start_ns: TimeNs,
        base: PlantConfig,
        segment_len: usize,
    ) -> Self {
        let count = states.len() / segment_len.max(1);
        let segments = (0..count).map(|j| j * segment_len..(j + 1) * segment_len).collect();
        let used = &states[..count * segment_len];
        let scale = std::array::from_fn(|i| {
            let n = used.len().max(1) as f64;
            let mean = used.iter().map(|s| s.state[i]).sum::<f64>() / n;
            let var = used.iter().map(|s| (s.state[i] - mean).powi(2)).sum::<f64>() / n;
            if var.sqrt() > 1e-12 { var.sqrt() } else { 1.0 }
        });
        let run = PlantValues {
            params: base.params,
            torque_bias_nm: base.disturbance.torque_bias_nm,
            input_delay_s: base.input_delay_ns as f64 * 1e-9,
        };
        Self {
            states,
            commands,
            motion_start_ns,
            base,
            run,
            segments,
            scale,
            free: Vec::new(),
        }
    }

    /// The number of residuals: four per sample used.
    pub fn residual_len(&self) -> usize {
        4 * self.segments.last().map_or(0, |s| s.end)
    }

    /// The values of every key at the fit's coordinates `theta` (of [`Self::free`]).
    pub fn values(&self, theta: &[f64]) -> PlantValues {
        let mut values = self.run;
        for (key, &t) in self.free.iter().zip(theta) {
            key.set(&mut values, key.value_of_theta(t, &self.run));
        }
        values
    }

    /// The plant configuration a trial simulates: the run's, with `values`, a constant delay
    /// and no fall (a bad trial must stay a large residual, not a stopped plant).
    fn config(&self, values: &PlantValues) -> PlantConfig {
        PlantConfig {
            params: values.params,
            input_delay_ns: seconds_to_ns(values.input_delay_s.max(0.0)),
            delay: DelayVariation::default(),
            fall_angle_rad: f64::MAX,
            disturbance: Disturbance {
                torque_bias_nm: values.torque_bias_nm,
                ..self.base.disturbance
            },
            ..self.base
        }
    }

    /// All residuals at `theta` and the segments' corrections `locals`, into `out`.
    pub fn residuals(&self, theta: &[f64], locals: &[Local], out: &mut [f64]) {
        let values = self.values(theta);
        let config = self.config(&values);
        for (j, range) in self.segments.iter().enumerate() {
            let slice = &mut out[4 * range.start..4 * range.end];
            self.segment(&config, range.clone(), &locals[j], slice);
        }
    }

    /// One segment's residuals.
    fn segment(&self, config: &PlantConfig, range: Range<usize>, local: &Local, out: &mut [f64]) {
        let start = self.states[range.start];
        let x0: [f64; 4] = std::array::from_fn(|i| start.state[i] + self.scale[i] * local[i]);
        let mut plant = Plant::resume(*config, self.motion_start_ns, start.sampled_ns, x0);
        let delay_ns = config.input_delay_ns;
        let end_ns = self.states[range.end - 1].sampled_ns;
        // The command acting at the start (the newest one due by then) and every later one.
        let due = self
            .commands
            .partition_point(|c| c.issued_ns.saturating_add(delay_ns) <= start.sampled_ns);
        for c in &self.commands[due.saturating_sub(1)..] {
            if c.issued_ns > end_ns {
                break;
            }
            plant.command(c.issued_ns, c.torque_nm);
        }
        let step_ns = config.step_ns.max(1);
        for (k, sample) in self.states[range].iter().enumerate() {
            // Whole grid steps by the lockstep loop's fast path, the rest (samples off the grid)
            // step by step; both are `advance` bit for bit.
            let t = plant.time_ns();
            if (t - self.motion_start_ns).is_multiple_of(step_ns) && sample.sampled_ns > t {
                plant.advance_steps((sample.sampled_ns - t) / step_ns, |_, _, _| {});
            }
            while plant.time_ns() < sample.sampled_ns {
                plant.advance_until(sample.sampled_ns);
            }
            let x = plant.state();
            for i in 0..4 {
                out[4 * k + i] = (x[i] - sample.state[i]) / self.scale[i];
            }
        }
    }

    /// The sum of squared residuals at `theta` (corrections zero): the τ search's cost.
    pub fn cost_at(&self, theta: &[f64], locals: &[Local]) -> f64 {
        let mut r = vec![0.0; self.residual_len()];
        self.residuals(theta, locals, &mut r);
        r.iter().map(|v| v * v).sum()
    }
}

/// The residuals and their finite-difference derivatives at one point.
pub(crate) struct Jacobian {
    /// The residuals.
    pub r: Vec<f64>,
    /// ∂r/∂θ_k, one column per free key.
    pub globals: Vec<Vec<f64>>,
    /// ∂r/∂(correction i of the segment the row belongs to), one column per channel.
    pub locals: [Vec<f64>; 4],
}

impl Shooting<'_> {
    /// The residuals and the forward-difference Jacobian at (`theta`, `locals`): one pass per
    /// free key, and one per channel for the corrections (each moves only its own segment, so
    /// all segments' correction i are stepped in the same pass). Passes run on all cores.
    pub fn jacobian(&self, theta: &[f64], locals: &[Local], r: &[f64]) -> Jacobian {
        let passes: Vec<usize> = (0..self.free.len() + 4).collect();
        let columns = par_map(passes, |k| {
            let mut out = vec![0.0; self.residual_len()];
            let step;
            if k < self.free.len() {
                let mut t = theta.to_vec();
                step = self.free[k].theta_step();
                t[k] += step;
                self.residuals(&t, locals, &mut out);
            } else {
                let i = k - self.free.len();
                step = LOCAL_STEP;
                let moved: Vec<Local> = locals
                    .iter()
                    .map(|l| {
                        let mut l = *l;
                        l[i] += step;
                        l
                    })
                    .collect();
                self.residuals(theta, &moved, &mut out);
            }
            for (o, base) in out.iter_mut().zip(r) {
                *o = (*o - base) / step;
            }
            out
        });
        let mut columns = columns.into_iter();
        let globals: Vec<Vec<f64>> = columns.by_ref().take(self.free.len()).collect();
        let locals = std::array::from_fn(|_| columns.next().unwrap_or_default());
        Jacobian {
            r: r.to_vec(),
            globals,
            locals,
        }
    }
}

/// `f` over `items` on up to all cores, results in order.
pub(crate) fn par_map<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(items.len().max(1));
    if workers <= 1 {
        return items.into_iter().map(f).collect();
    }
    let mut slots: Vec<Option<R>> = Vec::new();
    slots.resize_with(items.len(), || None);
    let mut queue: Vec<Vec<(usize, T)>> = (0..workers).map(|_| Vec::new()).collect();
    for (i, item) in items.into_iter().enumerate() {
        queue[i % workers].push((i, item));
    }
    let f = &f;
    let done: Vec<Vec<(usize, R)>> = std::thread::scope(|s| {
        let handles: Vec<_> = queue
            .into_iter()
            .map(|work| s.spawn(move || work.into_iter().map(|(i, t)| (i, f(t))).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    for (i, r) in done.into_iter().flatten() {
        slots[i] = Some(r);
    }
    slots.into_iter().flatten().collect()
}
