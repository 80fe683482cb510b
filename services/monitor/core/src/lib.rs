//! The monitor side of twip-rig: recording runs and presenting them.
//!
//! The rig's cores — the controller and the plant model — only produce
//! numbers; this crate turns them into files a person can look at:
//!
//! - [`csv`]: a buffered CSV time-series writer ([`CsvWriter`]) whose values
//!   read back bit-exact, and [`read_csv`] to load a recording again.
//! - [`plot`]: PNG line plots ([`render_png`]) of a grid of [`Panel`]s, with
//!   a per-pixel min/max envelope so long, chattering sliding-mode signals
//!   stay visible and render quickly.
//! - [`heatmap`]: PNG heatmaps ([`render_heatmap`]) of a metric over a two-parameter grid,
//!   with the boundary of a marked region (a sweep's falls) drawn.
//! - [`mod@mcap`]: MCAP recordings ([`McapRecorder`]) of JSON channels with
//!   JSON Schemas ([`json_schema_for`]), which Foxglove and PlotJuggler open.
//! - [`envelope`]: a series' min/max envelope in fixed memory, re-binned as a run grows (the
//!   run plot of a run of any length).
//! - [`ingest`]: the checked [`Recording`](ingest::Recording) of a real-time run, from the
//!   samples the monitor process receives, and the [`Lifecycle`](ingest::Lifecycle) that ends it.
//! - [`intake`]: each received sample checked, recorded and noted for the lifecycle.
//! - [`record`]: the run's files as samples arrive (CSV and MCAP from one field list per stream).
//! - [`playback`]: a run read back from its `run.mcap` (samples, events, metadata), for replay
//!   and identification.
//! - [`live`]: the live view's log line (when the output is not a terminal).
//! - [`tui`]: the live view on a terminal (ratatui): charts, timing, streams and events.
//!
//! The cores never depend on this crate. It is where the heavy
//! dependencies (plotters and its font and image stack) live, so that the
//! control code builds and tests without them.
//!
//! ```
//! use twip_monitor::{read_csv, render_png, CsvWriter, Panel, Series};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let csv = dir.path().join("run.csv");
//! let mut rec = CsvWriter::create(&csv, &["t", "theta"])?;
//! for i in 0..100 {
//!     let t = f64::from(i) * 0.01;
//!     rec.write_row(&[t, 0.1 * (-t).exp()])?;
//! }
//! rec.finish()?;
//!
//! let (columns, rows) = read_csv(&csv)?;
//! assert_eq!(columns, ["t", "theta"]);
//! assert_eq!(rows[1], [0.01, 0.1 * (-0.01f64).exp()]);
//!
//! let theta = Series::new("theta", rows.iter().map(|r| (r[0], r[1])));
//! let panel = Panel::new("Tilt", "t [s]", "theta [rad]")
//!     .with_series(theta)
//!     .with_reference("±0.13 rad bound", 0.13)
//!     .with_reference("±0.13 rad bound", -0.13);
//! let png = dir.path().join("tilt.png");
//! render_png(&png, &[panel], 1, (640, 360))?;
//! assert!(png.exists());
//! # Ok(()) }
//! ```

pub mod csv;
pub mod envelope;
#[cfg(any(test, feature = "test-fixtures"))]
pub mod fixtures;
pub mod heatmap;
pub mod ingest;
pub mod intake;
pub mod live;
pub mod mcap;
pub mod playback;
pub mod plot;
pub mod record;
pub mod tui;

pub use self::mcap::{ChannelId, JsonType, McapError, McapRecorder, json_bytes, json_schema_for};
pub use csv::{CsvWriter, RecordError, read_csv};
pub use heatmap::{Heatmap, render_heatmap};
pub use plot::{MAX_FIGURE_SIDE_PX, MIN_PANEL_SIZE_PX, Panel, PlotError, Series, render_png};
