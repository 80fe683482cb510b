//! Latency statistics in nanoseconds: an HDR histogram plus exact extremes and moments.
//!
//! [`LatencyStats`] records into a `hdrhistogram::Histogram<u64>` covering 1 ns .. 60 s at 3
//! significant digits (every percentile within 0.1 % of the true value; about 40 KiB, allocated
//! once in [`LatencyStats::new`], never while recording). Beside it, it keeps the exact minimum,
//! maximum, sum and sum of squares, so [`StatsSummary`]'s min, max, mean and standard deviation
//! are exact and only the percentiles carry the histogram's quantisation.
//!
//! Values above 60 s are recorded as 60 s and counted in [`LatencyStats::overflows`]; nothing here
//! panics.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::{
    DeserializeError, Deserializer, Serializer, V2DeflateSerializeError, V2DeflateSerializer, V2SerializeError,
    V2Serializer,
};

/// The lowest value the histogram tells apart from 0, ns.
pub const LOWEST_DISCERNIBLE_NS: u64 = 1;
/// The highest value recorded as itself, ns (60 s); larger values are clamped to it.
pub const HIGHEST_TRACKABLE_NS: u64 = 60_000_000_000;
/// Significant decimal digits of the histogram's buckets.
pub const SIGNIFICANT_DIGITS: u8 = 3;

/// The summary of a [`LatencyStats`]: the payload type every process sends, defined once in
/// `twip-shared-types`.
///
/// `min_ns`, `max_ns`, `mean_ns` and `stddev_ns` (population standard deviation) are exact; the
/// percentiles are the histogram's (the highest value equivalent to the true percentile at 3
/// significant digits), kept within `min_ns ..= max_ns`.
pub use twip_shared_types::payload::LatencySummary as StatsSummary;

const _: () = assert!(std::mem::size_of::<StatsSummary>() == 72);

/// Why a histogram could not be written out or read back.
#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    /// The V2 serializer failed.
    #[error("V2 serialization of the histogram failed: {0}")]
    Serialize(#[from] V2SerializeError),
    /// The compressed V2 serializer failed.
    #[error("compressed V2 serialization of the histogram failed: {0}")]
    SerializeDeflate(#[from] V2DeflateSerializeError),
    /// The text is not standard padded base64.
    #[error("the histogram text is not standard base64 (invalid at byte {position})")]
    Base64 {
        /// Byte offset where the text stops being valid base64.
        position: usize,
    },
    /// The bytes are not a V2 histogram.
    #[error("the histogram bytes are not a valid V2 histogram: {0}")]
    Deserialize(#[from] DeserializeError),
}

/// A latency recording: HDR histogram of nanoseconds, exact min/max/mean/stddev, overflow count.
#[derive(Clone, Debug)]
pub struct LatencyStats {
    histogram: Histogram<u64>,
    /// The histogram holds each value's excess over this (see [`LatencyStats::above`]).
    floor_ns: u64,
    overflows: u64,
    /// `u64::MAX` while empty.
    min_ns: u64,
    max_ns: u64,
    sum_ns: u128,
    sum_sq_ns: u128,
}

impl Default for LatencyStats {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyStats {
    /// An empty recording over 1 ns .. 60 s at 3 significant digits.
    pub fn new() -> Self {
        // The bounds are constants that satisfy every precondition of new_with_bounds (low >= 1,
        // high >= 2·low, sigfig <= 5); the unit test `constant_bounds_are_valid` checks it.
        #[allow(clippy::expect_used)]
        let histogram = Histogram::new_with_bounds(LOWEST_DISCERNIBLE_NS, HIGHEST_TRACKABLE_NS, SIGNIFICANT_DIGITS)
            .expect("constant histogram bounds are valid");
        LatencyStats {
            histogram,
            floor_ns: 0,
            overflows: 0,
            min_ns: u64::MAX,
            max_ns: 0,
            sum_ns: 0,
            sum_sq_ns: 0,
        }
    }

    /// An empty recording of values that are at least `floor_ns`, its histogram holding each
    /// value's excess over the floor: the percentiles then carry 0.1 % of the excess, not of the
    /// value. A command's achieved delay of τ = 10 ms + 3 µs comes out as such, where a plain
    /// recording's bucket would be 8 µs wide. A value below the floor counts as the floor in the
    /// percentiles (min, max and mean stay exact).
    pub fn above(floor_ns: u64) -> Self {
        Self {
            floor_ns: floor_ns.min(HIGHEST_TRACKABLE_NS),
            ..Self::new()
        }
    }

    /// Record one sample. Above 60 s it is recorded as 60 s and counted in
    /// [`overflows`](Self::overflows).
    pub fn record(&mut self, ns: u64) {
        let _ = self.record_counting_overflow(ns);
    }

    /// Record one sample of a periodic process whose samples are due every
    /// `expected_interval_ns`, correcting for coordinated omission.
    ///
    /// A sample larger than the interval means the samples that fell due meanwhile were never
    /// taken; they are recorded as the synthetic values `ns − interval`, `ns − 2·interval`, … down
    /// to `interval` (HdrHistogram's `recordValueWithExpectedInterval`), so a 10 ms stall of a
    /// 1 ms loop records 10 ms and the nine values 9 ms … 1 ms. Costs one record per synthetic
    /// value. An interval of 0 records the sample alone. Only the real sample can count as an
    /// overflow; the synthetic values are derived from its clamped value.
    pub fn record_with_expected_interval(&mut self, ns: u64, expected_interval_ns: u64) {
        let value = self.record_counting_overflow(ns);
        if expected_interval_ns == 0 || value <= expected_interval_ns {
            return;
        }
        let mut missing = value - expected_interval_ns;
        while missing >= expected_interval_ns {
            self.record_in_range(missing);
            missing -= expected_interval_ns;
        }
    }

    fn record_counting_overflow(&mut self, ns: u64) -> u64 {
        let value = if ns > HIGHEST_TRACKABLE_NS {
            self.overflows = self.overflows.saturating_add(1);
            HIGHEST_TRACKABLE_NS
        } else {
            ns
        };
        self.record_in_range(value);
        value
    }

    fn record_in_range(&mut self, value: u64) {
        // In range by construction, so the histogram's own clamping never acts.
        self.histogram.saturating_record(value.saturating_sub(self.floor_ns));
        self.min_ns = self.min_ns.min(value);
        self.max_ns = self.max_ns.max(value);
        let wide = u128::from(value);
        self.sum_ns = self.sum_ns.saturating_add(wide);
        self.sum_sq_ns = self.sum_sq_ns.saturating_add(wide * wide);
    }

    /// Number of samples recorded, synthetic coordinated-omission samples included.
    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// Number of samples above 60 s (recorded as 60 s).
    pub fn overflows(&self) -> u64 {
        self.overflows
    }

    /// The underlying histogram, for percentiles beyond the summary's: of the values' excess
    /// over the floor ([`Self::above`]; 0 unless set).
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.histogram
    }

    /// Count, exact min/max/mean/stddev and the p50/p90/p99/p99.9 percentiles; all zeros if empty.
    pub fn summary(&self) -> StatsSummary {
        let count = self.count();
        if count == 0 {
            return StatsSummary::default();
        }
        let (min_ns, max_ns) = (self.min_ns, self.max_ns);
        // The histogram reports the top of the percentile's bucket, which for the top samples can
        // lie above the exact maximum: keep every percentile within the exact extremes.
        let quantile = |q: f64| (self.floor_ns + self.histogram.value_at_quantile(q)).clamp(min_ns, max_ns);
        let (mean_ns, stddev_ns) = mean_and_stddev(count, self.sum_ns, self.sum_sq_ns);
        StatsSummary {
            count,
            min_ns,
            p50_ns: quantile(0.50),
            p90_ns: quantile(0.90),
            p99_ns: quantile(0.99),
            p999_ns: quantile(0.999),
            max_ns,
            mean_ns,
            stddev_ns,
        }
    }

    /// Add every sample of `other` to this recording (e.g. per-interval recordings into a
    /// run's total).
    /// Both must have the same floor ([`Self::above`]).
    pub fn merge(&mut self, other: &LatencyStats) {
        debug_assert_eq!(self.floor_ns, other.floor_ns, "recordings above different floors");
        // Both histograms have the same constant bounds, so `add` cannot run out of range.
        let added = self.histogram.add(&other.histogram);
        debug_assert!(added.is_ok(), "histograms with equal bounds always add");
        self.overflows = self.overflows.saturating_add(other.overflows);
        self.min_ns = self.min_ns.min(other.min_ns);
        self.max_ns = self.max_ns.max(other.max_ns);
        self.sum_ns = self.sum_ns.saturating_add(other.sum_ns);
        self.sum_sq_ns = self.sum_sq_ns.saturating_add(other.sum_sq_ns);
    }

    /// Forget every sample (keeps the allocation).
    pub fn reset(&mut self) {
        self.histogram.reset();
        self.overflows = 0;
        self.min_ns = u64::MAX;
        self.max_ns = 0;
        self.sum_ns = 0;
        self.sum_sq_ns = 0;
    }

    /// The full histogram in HdrHistogram's V2 binary format (uncompressed, cookie `0x1c849313`),
    /// as standard base64: the text starts with `HISTE`. Read it back with
    /// [`histogram_from_base64`]. Allocates; not for the real-time loop.
    pub fn to_base64_v2(&self) -> Result<String, StatsError> {
        let mut bytes = Vec::new();
        V2Serializer::new().serialize(&self.histogram, &mut bytes)?;
        Ok(crate::base64::encode(&bytes))
    }

    /// The full histogram in HdrHistogram's compressed V2 format (cookie `0x1c849314`), as
    /// standard base64: the text starts with `HISTF`, the form HdrHistogram's `.hlog` interval
    /// logs and their tools use. Read it back with [`histogram_from_base64`].
    pub fn to_base64_v2_deflate(&self) -> Result<String, StatsError> {
        let mut bytes = Vec::new();
        V2DeflateSerializer::new().serialize(&self.histogram, &mut bytes)?;
        Ok(crate::base64::encode(&bytes))
    }
}

/// Read a histogram written by [`LatencyStats::to_base64_v2`] or
/// [`LatencyStats::to_base64_v2_deflate`] (or by any HdrHistogram implementation in V2 or
/// compressed V2 format). Whitespace around the text is ignored.
pub fn histogram_from_base64(text: &str) -> Result<Histogram<u64>, StatsError> {
    let trimmed = text.trim();
    let offset = text.len() - text.trim_start().len();
    let bytes = crate::base64::decode(trimmed).map_err(|position| StatsError::Base64 {
        position: position + offset,
    })?;
    Ok(Deserializer::new().deserialize(&mut bytes.as_slice())?)
}

/// Mean and population standard deviation from the count, sum and sum of squares.
fn mean_and_stddev(count: u64, sum: u128, sum_sq: u128) -> (f64, f64) {
    if count == 0 {
        return (0.0, 0.0);
    }
    let n = count as f64;
    let mean = sum as f64 / n;
    let wide_count = u128::from(count);
    // n²·variance = n·Σv² − (Σv)², exact in integers as long as it fits (it does for any
    // realistic run: 10⁸ samples of 1 ms give 10³⁸ > 10²⁶); else the floating-point form.
    let variance = match (wide_count.checked_mul(sum_sq), sum.checked_mul(sum)) {
        (Some(n_sum_sq), Some(sum_squared)) => n_sum_sq.saturating_sub(sum_squared) as f64 / (n * n),
        _ => (sum_sq as f64 / n - mean * mean).max(0.0),
    };
    (mean, variance.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn uniform(range: std::ops::RangeInclusive<u64>) -> LatencyStats {
        let mut stats = LatencyStats::new();
        for v in range {
            stats.record(v);
        }
        stats
    }

    /// Within the histogram's precision: 3 significant digits, i.e. 0.1 % of the value.
    fn assert_hdr_close(actual: u64, expected: u64) {
        let tolerance = expected / 1000 + 1;
        assert!(
            actual.abs_diff(expected) <= tolerance,
            "{actual} is not within {tolerance} of {expected}"
        );
    }

    #[test]
    fn a_floor_keeps_small_excesses_over_a_large_delay_apart() {
        // 10 ms + 1..=1000 µs·k/1000: the p50 is 10 ms + 500 µs (to 0.1 % of the 500 µs excess,
        // ±0.5 µs) above the floor; without it, within 0.1 % of 10.5 ms (±10.5 µs).
        let (mut floored, mut plain) = (LatencyStats::above(10 * MS), LatencyStats::new());
        for k in 1..=1000 {
            floored.record(10 * MS + k * 1000);
            plain.record(10 * MS + k * 1000);
        }
        let (f, p) = (floored.summary(), plain.summary());
        assert!(f.p50_ns.abs_diff(10 * MS + 500_000) <= 501, "{}", f.p50_ns);
        assert!(p.p50_ns.abs_diff(10 * MS + 500_000) <= 10_501, "{}", p.p50_ns);
        // Exact figures do not depend on the floor.
        assert_eq!((f.min_ns, f.max_ns, f.count), (p.min_ns, p.max_ns, p.count));
        assert_eq!(f.mean_ns, p.mean_ns);
        // A value below the floor counts as the floor, and percentiles stay within the exact
        // extremes: 9 ms and 12 ms read as a p50 of 10 ms.
        let mut low = LatencyStats::above(10 * MS);
        low.record(9 * MS);
        low.record(12 * MS);
        assert_eq!((low.summary().min_ns, low.summary().p50_ns), (9 * MS, 10 * MS));
        // 3 µs beyond a 10 ms floor reads as 3 µs beyond, not as a bucket 8 µs wide.
        let mut beyond = LatencyStats::above(10 * MS);
        for _ in 0..100 {
            beyond.record(10 * MS + 3_000);
        }
        assert_eq!(beyond.summary().p99_ns, 10 * MS + 3_000);
    }

    #[test]
    fn constant_bounds_are_valid() {
        assert!(
            Histogram::<u64>::new_with_bounds(LOWEST_DISCERNIBLE_NS, HIGHEST_TRACKABLE_NS, SIGNIFICANT_DIGITS).is_ok()
        );
        let stats = LatencyStats::new();
        assert_eq!(stats.histogram().high(), HIGHEST_TRACKABLE_NS);
        assert_eq!(stats.histogram().sigfig(), SIGNIFICANT_DIGITS);
    }

    #[test]
    fn an_empty_recording_summarises_to_zeros() {
        let stats = LatencyStats::new();
        assert_eq!(stats.count(), 0);
        let summary = stats.summary();
        assert_eq!(summary, StatsSummary::default());
        assert_eq!(summary.count, 0);
        assert_eq!(summary.max_ns, 0);
        assert_eq!(summary.mean_ns, 0.0);
    }

    #[test]
    fn percentiles_of_a_uniform_distribution() {
        let stats = uniform(1..=10_000);
        let s = stats.summary();
        assert_eq!(s.count, 10_000);
        assert_eq!(s.min_ns, 1);
        assert_eq!(s.max_ns, 10_000);
        assert_hdr_close(s.p50_ns, 5_000);
        assert_hdr_close(s.p90_ns, 9_000);
        assert_hdr_close(s.p99_ns, 9_900);
        assert_hdr_close(s.p999_ns, 9_990);
        // Exact: mean (n+1)/2, population standard deviation sqrt((n²−1)/12).
        assert_eq!(s.mean_ns, 5_000.5);
        let n = 10_000.0_f64;
        let stddev = ((n * n - 1.0) / 12.0).sqrt();
        assert!((s.stddev_ns - stddev).abs() < 1e-6, "{} vs {stddev}", s.stddev_ns);
        assert!((s.stddev_ns - 2_886.751).abs() < 1e-3);
    }

    #[test]
    fn percentiles_stay_within_the_exact_extremes() {
        let mut stats = LatencyStats::new();
        stats.record(10_001);
        let s = stats.summary();
        // The bucket of 10 001 ns reaches up to 10 007 ns; the summary does not.
        assert!(stats.histogram().value_at_quantile(0.999) > 10_001);
        assert_eq!(
            (s.min_ns, s.p50_ns, s.p999_ns, s.max_ns),
            (10_001, 10_001, 10_001, 10_001)
        );
        assert_eq!(s.stddev_ns, 0.0);
    }

    #[test]
    fn zero_is_a_valid_sample() {
        let mut stats = LatencyStats::new();
        stats.record(0);
        stats.record(4);
        let s = stats.summary();
        assert_eq!(
            (s.count, s.min_ns, s.max_ns, s.mean_ns, s.stddev_ns),
            (2, 0, 4, 2.0, 2.0)
        );
    }

    #[test]
    fn merging_two_halves_gives_the_whole() {
        let whole = uniform(1..=10_000);
        let mut first = uniform(1..=5_000);
        let second = uniform(5_001..=10_000);
        first.merge(&second);
        assert_eq!(first.count(), whole.count());
        assert_eq!(first.summary(), whole.summary());
        assert_eq!(first.histogram(), whole.histogram());
        // Merging an empty recording changes nothing.
        first.merge(&LatencyStats::new());
        assert_eq!(first.summary(), whole.summary());
    }

    #[test]
    fn coordinated_omission_correction_fills_in_the_missed_samples() {
        let mut stats = LatencyStats::new();
        stats.record_with_expected_interval(10 * MS, MS);
        assert_eq!(stats.count(), 10, "the stall and 9 synthetic samples");
        let s = stats.summary();
        assert_eq!((s.min_ns, s.max_ns), (MS, 10 * MS));
        assert_eq!(s.mean_ns, 5.5 * MS as f64);
        // The same as hdrhistogram's own correction.
        let mut reference = Histogram::<u64>::new_with_bounds(1, HIGHEST_TRACKABLE_NS, 3).unwrap();
        reference.record_correct(10 * MS, MS).unwrap();
        assert_eq!(stats.histogram(), &reference);
    }

    #[test]
    fn coordinated_omission_correction_leaves_short_samples_alone() {
        let mut stats = LatencyStats::new();
        stats.record_with_expected_interval(MS, MS);
        stats.record_with_expected_interval(MS / 2, MS);
        stats.record_with_expected_interval(10 * MS, 0);
        assert_eq!(stats.count(), 3);
        // Not a whole interval beyond it: 1.5 ms at 1 ms adds nothing either (0.5 ms < 1 ms).
        stats.record_with_expected_interval(3 * MS / 2, MS);
        assert_eq!(stats.count(), 4);
        stats.record_with_expected_interval(2 * MS, MS);
        assert_eq!(stats.count(), 6);
    }

    #[test]
    fn values_above_the_range_are_clamped_and_counted() {
        let mut stats = LatencyStats::new();
        stats.record(5);
        stats.record(HIGHEST_TRACKABLE_NS);
        assert_eq!(stats.overflows(), 0);
        stats.record(HIGHEST_TRACKABLE_NS + 1);
        stats.record(u64::MAX);
        assert_eq!(stats.overflows(), 2);
        assert_eq!(stats.count(), 4);
        let s = stats.summary();
        assert_eq!(s.max_ns, HIGHEST_TRACKABLE_NS);
        assert_eq!(s.p999_ns, HIGHEST_TRACKABLE_NS);
        // A clamped stall with correction does not loop forever or overflow the counter twice.
        stats.record_with_expected_interval(u64::MAX, HIGHEST_TRACKABLE_NS / 4);
        assert_eq!(stats.overflows(), 3);
        assert_eq!(stats.count(), 4 + 1 + 3);
    }

    #[test]
    fn reset_forgets_everything() {
        let mut stats = uniform(1..=100);
        stats.record(u64::MAX);
        stats.reset();
        assert_eq!(stats.count(), 0);
        assert_eq!(stats.overflows(), 0);
        assert_eq!(stats.summary(), StatsSummary::default());
        stats.record(7);
        assert_eq!((stats.summary().min_ns, stats.summary().max_ns), (7, 7));
    }

    #[test]
    fn base64_v2_round_trips_through_the_v2_deserializer() {
        let mut stats = uniform(1..=10_000);
        stats.record_with_expected_interval(25 * MS, MS);
        let text = stats.to_base64_v2().unwrap();
        // The uncompressed V2 cookie 0x1c849313 reads "HISTE" in base64.
        assert!(text.starts_with("HISTE"), "{}", &text[..8]);
        let decoded = histogram_from_base64(&text).unwrap();
        assert_eq!(decoded.len(), stats.count());
        assert_eq!(decoded.max(), stats.histogram().max());
        assert!(decoded.equivalent(decoded.max(), stats.summary().max_ns));
        assert_eq!(&decoded, stats.histogram());
        // Trailing newline of a file line is fine.
        assert_eq!(
            histogram_from_base64(&format!(" {text}\n")).unwrap().len(),
            stats.count()
        );
    }

    #[test]
    fn compressed_base64_v2_round_trips_too() {
        let stats = uniform(1..=10_000);
        let text = stats.to_base64_v2_deflate().unwrap();
        assert!(text.starts_with("HISTF"), "{}", &text[..8]);
        let decoded = histogram_from_base64(&text).unwrap();
        assert_eq!(decoded.len(), 10_000);
        assert_eq!(&decoded, stats.histogram());
    }

    #[test]
    fn an_empty_histogram_round_trips() {
        let decoded = histogram_from_base64(&LatencyStats::new().to_base64_v2().unwrap()).unwrap();
        assert_eq!(decoded.len(), 0);
    }

    #[test]
    fn bad_histogram_text_is_an_error() {
        assert!(matches!(
            histogram_from_base64("  HIST!AAA"),
            Err(StatsError::Base64 { position: 6 })
        ));
        assert!(matches!(
            histogram_from_base64("Zm9vYmFy"),
            Err(StatsError::Deserialize(_))
        ));
    }

    #[test]
    fn the_exact_moments_fall_back_to_floating_point_when_huge() {
        // n·Σv² overflows u128: the floating-point form still gives the right answer.
        let count = 1_000_000_000_000;
        let v = u128::from(HIGHEST_TRACKABLE_NS);
        assert!(u128::from(count).checked_mul(v * v * u128::from(count)).is_none());
        let (mean, stddev) = mean_and_stddev(count, v * u128::from(count), v * v * u128::from(count));
        assert!((mean - HIGHEST_TRACKABLE_NS as f64).abs() / mean < 1e-12);
        assert!(stddev / mean < 1e-6);
    }
}
