//! Device clock → host clock (docs/serial-protocol.md §5).
//!
//! The device counts microseconds in a wrapping u32; [`DeviceClock`] unwraps it. [`ClockSync`]
//! fits `host_ns = a + b · device_us` from ping/pong exchanges: a ping sent at host t0 and its
//! pong received at t3 pair the device's (rx + tx)/2 with the host's
//! ((t0 + w_ping) + (t3 − w_pong))/2, where w are the frames' wire times at the baud (the device
//! stamps rx at a frame's last byte and tx at its first). The error is at most half the round
//! trip's queueing, so per window of pings only the smallest round trip is kept (queued
//! exchanges are longer, never shorter), and a least-squares line through the last windows'
//! points follows the drift of the device's oscillator (tens of ppm).

/// Unwraps a wrapping u32 microsecond counter into u64.
#[derive(Clone, Copy, Debug, Default)]
pub struct DeviceClock {
    last: Option<(u32, u64)>,
}

impl DeviceClock {
    /// The unwrapped value of `raw`, which may be a little older than the newest seen.
    pub fn extend(&mut self, raw: u32) -> u64 {
        let ext = self.peek(raw);
        if self
            .last
            .is_none_or(|(last_raw, _)| raw.wrapping_sub(last_raw) as i32 > 0)
        {
            self.last = Some((raw, ext));
        }
        ext
    }

    /// The unwrapped value of `raw` without taking it as the newest (for a stamp still to be
    /// checked: a rejected one must not move the clock).
    pub fn peek(&self, raw: u32) -> u64 {
        match self.last {
            // Start high enough that slightly older stamps stay positive.
            None => u64::from(raw) + (1 << 32),
            Some((last_raw, last_ext)) => last_ext.wrapping_add_signed(i64::from(raw.wrapping_sub(last_raw) as i32)),
        }
    }
}

/// Pings per window; the fastest round trip of each becomes a point.
pub const PINGS_PER_WINDOW: usize = 4;
/// Points in the fit.
pub const FIT_POINTS: usize = 16;

/// One exchange reduced to a (device µs, host ns) pair with its round trip.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Point {
    device_us: f64,
    host_ns: f64,
    rtt_ns: f64,
}

/// The offset/drift estimator.
#[derive(Clone, Debug)]
pub struct ClockSync {
    clock: DeviceClock,
    window_best: Option<Point>,
    window_count: usize,
    points: [Point; FIT_POINTS],
    n_points: usize,
    next_point: usize,
    /// host_ns = a + b (device_us − x0), with x0 the first point's device time.
    fit: Option<(f64, f64, f64)>,
    ping_wire_ns: u64,
    pong_wire_ns: u64,
}

impl ClockSync {
    /// A sync for a link whose ping and pong frames take these wire times, ns.
    pub fn new(ping_wire_ns: u64, pong_wire_ns: u64) -> Self {
        Self {
            clock: DeviceClock::default(),
            window_best: None,
            window_count: 0,
            points: [Point {
                device_us: 0.0,
                host_ns: 0.0,
                rtt_ns: 0.0,
            }; FIT_POINTS],
            n_points: 0,
            next_point: 0,
            fit: None,
            ping_wire_ns,
            pong_wire_ns,
        }
    }

    /// Unwraps a device stamp.
    pub fn extend(&mut self, raw_us: u32) -> u64 {
        self.clock.extend(raw_us)
    }

    /// Unwraps a device stamp without taking it as the newest ([`DeviceClock::peek`]).
    pub fn peek(&self, raw_us: u32) -> u64 {
        self.clock.peek(raw_us)
    }

    /// Half the largest round trip among the fit's points: how far off the mapping may be, ns.
    pub fn uncertainty_ns(&self) -> f64 {
        self.points[..self.n_points]
            .iter()
            .map(|p| 0.5 * p.rtt_ns.max(0.0))
            .fold(0.0, f64::max)
    }

    /// How far the exchange of a pong (as for [`Self::pong`]) lies from the fit, and how far it
    /// may: its own half round trip, the fit's uncertainty and `slack_ns`. `None` before the
    /// first point.
    pub fn fit_error(
        &self,
        t0_ns: u64,
        t3_ns: u64,
        device_rx_us: u32,
        device_tx_us: u32,
        slack_ns: f64,
    ) -> Option<(f64, f64)> {
        self.fit?;
        let p = self.point(
            t0_ns,
            t3_ns,
            self.peek(device_rx_us) as f64,
            self.peek(device_tx_us) as f64,
        );
        let predicted = self.to_host_f64(p.device_us)?;
        Some((
            p.host_ns - predicted,
            0.5 * p.rtt_ns.abs() + self.uncertainty_ns() + slack_ns,
        ))
    }

    fn point(&self, t0_ns: u64, t3_ns: u64, rx: f64, tx: f64) -> Point {
        let host_rx = t0_ns as f64 + self.ping_wire_ns as f64;
        let host_tx = t3_ns as f64 - self.pong_wire_ns as f64;
        Point {
            device_us: 0.5 * (rx + tx),
            host_ns: 0.5 * (host_rx + host_tx),
            rtt_ns: t3_ns as f64 - t0_ns as f64 - (tx - rx) * 1e3,
        }
    }

    /// True once the mapping has at least one point.
    pub fn is_synced(&self) -> bool {
        self.fit.is_some()
    }

    /// Points in the fit.
    pub fn points(&self) -> usize {
        self.n_points
    }

    /// Takes a pong: the ping left at host `t0_ns`, the pong arrived at `t3_ns`.
    pub fn pong(&mut self, t0_ns: u64, t3_ns: u64, device_rx_us: u32, device_tx_us: u32) {
        if t3_ns < t0_ns {
            return;
        }
        let rx = self.extend(device_rx_us) as f64;
        let tx = self.extend(device_tx_us) as f64;
        if tx < rx {
            return;
        }
        let point = self.point(t0_ns, t3_ns, rx, tx);
        if self.window_best.is_none_or(|b| point.rtt_ns < b.rtt_ns) {
            self.window_best = Some(point);
        }
        self.window_count += 1;
        // The first point comes from the first pong, so the mapping is usable at once.
        if self.window_count >= PINGS_PER_WINDOW || self.fit.is_none() {
            if let Some(best) = self.window_best.take() {
                self.add_point(best);
            }
            self.window_count = 0;
        }
    }

    fn add_point(&mut self, p: Point) {
        self.points[self.next_point] = p;
        self.next_point = (self.next_point + 1) % FIT_POINTS;
        self.n_points = (self.n_points + 1).min(FIT_POINTS);
        let pts = &self.points[..self.n_points];
        let x0 = pts.iter().map(|p| p.device_us).fold(f64::INFINITY, f64::min);
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p.device_us - x0).sum::<f64>() / n;
        let my = pts.iter().map(|p| p.host_ns).sum::<f64>() / n;
        let sxx: f64 = pts.iter().map(|p| (p.device_us - x0 - mx).powi(2)).sum();
        let sxy: f64 = pts.iter().map(|p| (p.device_us - x0 - mx) * (p.host_ns - my)).sum();
        // Too few or too close points: offset only, nominal rate (1000 ns per µs).
        let slope = if self.n_points >= 4 && sxx > 1e10 {
            sxy / sxx
        } else {
            1000.0
        };
        // A drift beyond 0.1 % is not a crystal: keep the nominal rate.
        let slope = if (slope - 1000.0).abs() > 1.0 { 1000.0 } else { slope };
        self.fit = Some((my - slope * mx, slope, x0));
    }

    /// The host instant of an unwrapped device time, ns; `None` before the first pong.
    pub fn to_host_ns(&self, device_us: u64) -> Option<u64> {
        let t = self.to_host_f64(device_us as f64)?;
        (t >= 0.0).then_some(t as u64)
    }

    /// [`Self::to_host_ns`] without rounding or the floor at 0.
    pub fn to_host_f64(&self, device_us: f64) -> Option<f64> {
        let (a, b, x0) = self.fit?;
        let t = a + b * (device_us - x0);
        t.is_finite().then_some(t)
    }

    /// The fitted rate, ns per device µs (1000 = no drift).
    pub fn rate_ns_per_us(&self) -> Option<f64> {
        self.fit.map(|(_, b, _)| b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwraps_across_the_u32_boundary_and_accepts_older_stamps() {
        let mut c = DeviceClock::default();
        let a = c.extend(u32::MAX - 5);
        let b = c.extend(4);
        assert_eq!(b - a, 10);
        let older = c.extend(u32::MAX - 1);
        assert_eq!(b - older, 6);
        assert_eq!(c.extend(10) - b, 6);
    }

    /// A simulated link: device_us = (host_ns · (1 + drift) + offset) / 1000, wrapping; each
    /// exchange has a wire time each way and a random extra queueing delay on each leg.
    #[test]
    fn converges_on_a_simulated_offset_and_drift() {
        let drift_ppm = 80.0;
        let offset_ns = 3_700_123_456.0_f64; // device booted earlier; wraps after ~71 min
        let device_us = |host_ns: f64| (((host_ns * (1.0 + drift_ppm * 1e-6)) + offset_ns) / 1000.0) as u64 as u32;
        let (w_ping, w_pong) = (152_000u64, 239_000u64); // 14 and 22 bytes at 921 600 baud
        let mut sync = ClockSync::new(w_ping, w_pong);
        let mut seed: u64 = 7;
        let mut jitter = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            // Mostly small, sometimes 2 ms of queueing.
            let u = (seed >> 40) as f64 / (1u64 << 24) as f64;
            if u > 0.8 { 2_000_000.0 * u } else { 50_000.0 * u }
        };
        let start = 5_000_000_000.0;
        for k in 0..200 {
            let t0 = start + k as f64 * 50e6; // 20 Hz pings for 10 s
            let rx_host = t0 + w_ping as f64 + jitter();
            let tx_host = rx_host + 20_000.0;
            let t3 = tx_host + w_pong as f64 + jitter();
            sync.pong(t0 as u64, t3 as u64, device_us(rx_host), device_us(tx_host));
        }
        // Map a device stamp taken at a known host instant just after the last ping.
        let truth = start + 10.1e9;
        let raw = device_us(truth);
        let ext = sync.extend(raw);
        let mapped = sync.to_host_ns(ext).unwrap() as f64;
        assert!((mapped - truth).abs() < 30_000.0, "error {} ns", mapped - truth);
        // The drift: host ns per device µs = 1000 / (1 + drift).
        let rate = sync.rate_ns_per_us().unwrap();
        let expected = 1000.0 / (1.0 + drift_ppm * 1e-6);
        assert!((rate - expected).abs() < 0.005, "{rate} vs {expected}");
    }

    #[test]
    fn not_synced_before_a_pong_and_bad_pongs_are_ignored() {
        let mut sync = ClockSync::new(0, 0);
        assert_eq!(sync.to_host_ns(1), None);
        sync.pong(10, 5, 0, 0); // arrived before it left
        sync.pong(10, 20, 100, 50); // sent before received
        assert!(!sync.is_synced());
        sync.pong(1_000_000, 1_100_000, 500, 510);
        assert!(sync.is_synced());
    }
}
