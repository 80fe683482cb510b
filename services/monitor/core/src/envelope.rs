//! A time series kept in fixed memory however long the run: its min/max envelope over a fixed
//! number of equal time buckets, re-binned (bucket width doubled, neighbours merged) whenever
//! the series outgrows them. Drawn as the bucket extremes in time order, it gives the plot's
//! per-pixel-column envelope ([`crate::render_png`]) as long as there are more buckets than
//! pixel columns: fast chattering stays visible in an hour-long run.

/// The extremes of one bucket: (t, v) of its smallest and of its largest value.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Bucket {
    min: (f64, f64),
    max: (f64, f64),
}

impl Bucket {
    fn merge(self, other: Bucket) -> Bucket {
        Bucket {
            min: if other.min.1 < self.min.1 { other.min } else { self.min },
            max: if other.max.1 > self.max.1 { other.max } else { self.max },
        }
    }
}

/// The min/max envelope of a series over `t` ≥ 0 in at most `capacity` buckets.
#[derive(Clone, Debug, PartialEq)]
pub struct Envelope {
    width: f64,
    buckets: Vec<Option<Bucket>>,
}

/// Buckets per series of a run plot: more than the pixel columns of a panel.
pub const RUN_PLOT_BUCKETS: usize = 2048;

impl Envelope {
    /// An empty envelope of `capacity` buckets (at least 2), each `initial_width` wide at first
    /// (the same unit as `t`).
    pub fn new(capacity: usize, initial_width: f64) -> Self {
        Self {
            width: if initial_width > 0.0 { initial_width } else { 1e-3 },
            buckets: Vec::with_capacity(capacity.max(2)),
        }
    }

    /// Adds the point (t, v); non-finite points and t < 0 are skipped.
    pub fn push(&mut self, t: f64, v: f64) {
        if !(t.is_finite() && v.is_finite()) || t < 0.0 {
            return;
        }
        let capacity = self.buckets.capacity();
        let mut index = (t / self.width) as usize;
        while index >= capacity {
            self.rebin();
            index = (t / self.width) as usize;
        }
        if index >= self.buckets.len() {
            self.buckets.resize(index + 1, None);
        }
        let point = Bucket {
            min: (t, v),
            max: (t, v),
        };
        let slot = &mut self.buckets[index];
        *slot = Some(slot.map_or(point, |b| b.merge(point)));
    }

    /// Doubles the bucket width: bucket i of the new grid is buckets 2i and 2i + 1 of the old.
    fn rebin(&mut self) {
        let old = std::mem::take(&mut self.buckets);
        let mut merged = Vec::with_capacity(old.capacity());
        for pair in old.chunks(2) {
            merged.push(pair.iter().flatten().copied().reduce(Bucket::merge));
        }
        self.buckets = merged;
        self.width *= 2.0;
    }

    /// The envelope as points in time order: each bucket's two extremes by their time.
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(2 * self.buckets.len());
        for b in self.buckets.iter().flatten() {
            let (first, second) = if b.min.0 <= b.max.0 {
                (b.min, b.max)
            } else {
                (b.max, b.min)
            };
            out.push(first);
            if second != first {
                out.push(second);
            }
        }
        out
    }

    /// The current bucket width.
    pub fn bucket_width(&self) -> f64 {
        self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_envelope_keeps_every_columns_extremes_in_fixed_memory() {
        // One hour at 1 kHz of a slow sine with a ±1 square wave at 250 Hz on top.
        let signal = |k: u64| {
            let t = k as f64 * 1e-3;
            (t * 1e-3).sin() + if (k / 2).is_multiple_of(2) { 1.0 } else { -1.0 }
        };
        let n = 3_600_000_u64;
        let mut e = Envelope::new(RUN_PLOT_BUCKETS, 1e-3);
        for k in 0..n {
            e.push(k as f64 * 1e-3, signal(k));
        }
        assert!(e.buckets.len() <= RUN_PLOT_BUCKETS);
        assert_eq!(e.buckets.capacity(), RUN_PLOT_BUCKETS, "no growth beyond the buckets");
        let points = e.points();
        assert!(points.len() <= 2 * RUN_PLOT_BUCKETS);
        assert!(points.windows(2).all(|w| w[0].0 <= w[1].0), "time order");
        // Against a direct computation over 900 columns: every column's min and max of the full
        // series are the min and max of the envelope points in it (buckets nest in columns
        // up to one bucket at each column edge).
        let columns = 900;
        let span = n as f64 * 1e-3;
        let mut full = vec![(f64::INFINITY, f64::NEG_INFINITY); columns];
        let mut kept = full.clone();
        let column = |t: f64| ((t / span * columns as f64) as usize).min(columns - 1);
        for k in 0..n {
            let t = k as f64 * 1e-3;
            let c = &mut full[column(t)];
            *c = (c.0.min(signal(k)), c.1.max(signal(k)));
        }
        for &(t, v) in &points {
            let c = &mut kept[column(t)];
            *c = (c.0.min(v), c.1.max(v));
        }
        for (i, (f, k)) in full.iter().zip(&kept).enumerate() {
            assert!(
                (f.0 - k.0).abs() < 1e-2 && (f.1 - k.1).abs() < 1e-2,
                "column {i}: {f:?} vs {k:?}"
            );
        }
        // The chattering is visible: the envelope spans ±1 around the slow sine everywhere.
        assert!(kept.iter().all(|c| c.1 - c.0 > 1.9));
    }

    #[test]
    fn a_short_series_is_kept_point_by_point() {
        let mut e = Envelope::new(16, 1.0);
        for (t, v) in [(0.5, 1.0), (1.5, -2.0), (2.5, f64::NAN), (3.5, 4.0)] {
            e.push(t, v);
        }
        assert_eq!(e.points(), vec![(0.5, 1.0), (1.5, -2.0), (3.5, 4.0)]);
        e.push(40.0, 0.0);
        assert_eq!(e.bucket_width(), 4.0);
        // Buckets [0, 4) merged: min −2 at 1.5 and max 4 at 3.5, in time order.
        assert_eq!(e.points(), vec![(1.5, -2.0), (3.5, 4.0), (40.0, 0.0)]);
    }
}
