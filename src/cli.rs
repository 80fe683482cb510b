//! Command-line types (clap). `main.rs` only dispatches on them.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

/// twip-rig: a hardware-in-the-loop rig for a two-wheeled inverted pendulum (TWIP) under the
/// robust delayed controller of Zhou & Wang (optimal tracking + integral sliding mode on a
/// predictor state).
///
/// Every subcommand reads one launch file (default `launch.toml`); `--set dotted.key=value`
/// overrides any key of it for one run, e.g. `--set plant.input_delay_s=0.015`.
#[derive(Debug, Parser)]
#[command(name = "twip-rig", version, about, long_about, propagate_version = true)]
pub struct Cli {
    /// What to do; without one, `launch` runs the rig on `launch.toml`.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the real-time rig: plant, controller and monitor as three processes over iceoryx2.
    ///
    /// Starts `twip-rig plant`, `twip-rig controller` and `twip-rig monitor` with the same launch
    /// file and overrides, waits until all are connected before the motion starts, supervises
    /// them and stops all on Ctrl-C or at the end. The monitor leaves summary.json, plots, CSV,
    /// MCAP and report.md in `rig.out_dir`. Exit codes: 0 done, 2 the pendulum fell, 3 a service
    /// died or lost its peer, 4 the controller's deadline-miss budget was exceeded, 130 interrupted.
    Launch(LaunchArgs),
    /// The plant process alone (the launcher starts it; run it by hand in its own terminal).
    Plant(ServiceArgs),
    /// The controller process alone (the launcher starts it; run it by hand in its own terminal).
    Controller(ServiceArgs),
    /// The monitor process alone (the launcher starts it; run it by hand in its own terminal).
    ///
    /// With `--remote`: a monitor of a rig on another host, reached through `twip-rig tunnel
    /// --remote` on this one. It records and reports like the rig's own monitor but holds no
    /// role and publishes nothing, so the rig never waits for it.
    Monitor(MonitorArgs),
    /// Join this host's rig services to another host's through iceoryx2's link over Zenoh.
    ///
    /// On the robot, beside the rig: `twip-rig tunnel --listen tcp/0.0.0.0:7447`. On the laptop:
    /// `twip-rig tunnel --connect tcp/ROBOT:7447 --remote`, then `twip-rig monitor --remote`
    /// with the same rig.name. Every service `twip/<rig.name>/*` is bridged, 1 kHz streams
    /// without loss; the rig's publishers never wait for the tunnel. Needs a build with
    /// `--features remote`. Runs until Ctrl-C.
    Tunnel(TunnelArgs),
    /// Print the controller design: A, B, B0, P_z, the gain K, b_z(t), the switching gain.
    ///
    /// The design of Sect. 3 of the paper for the configured model, delay and weights: B0 =
    /// e^(−Aτ)B, P_z from the Riccati equation (15) with t_f = ∞, b_z(t) from eq. (16) in closed
    /// form, the switching gain (G B0)⁻¹(μ + D‖G e^(−Aτ)‖) of eq. (19).
    Design(DesignArgs),
    /// Run the configured scenario in lockstep (controller and plant on one simulated clock).
    ///
    /// Writes `sim.csv` (t, φ, φ̇, x, ẋ, x̄, u0, u1, u, s, J per control step), `sim.png` and
    /// `summary.json` to the output folder and prints the summary.
    Sim(SimArgs),
    /// Reproduce the paper's Sect. 4: Figs. 2–7 as PNG and a table of every printed number.
    ///
    /// Runs the nominal and uncertain scenarios (Ω = 200 Hz and 0.02 Hz) and τ = 0.015 s, and
    /// writes `paper.md` with each printed value or claim beside the rig's, pass or fail.
    /// Exits non-zero when a row fails.
    Paper(PaperArgs),
    /// Check this machine before a hardware-in-the-loop session; exits 1 on errors.
    ///
    /// Real-time permissions (SCHED_FIFO tried on a thread, RLIMIT_RTPRIO, RLIMIT_MEMLOCK, root or
    /// capabilities), the kernel's preemption model, the CPU frequency governor,
    /// /dev/cpu_dma_latency, isolated CPUs, the rig files in /dev/shm and the private
    /// directories (what rigs keep by design, counted; stale ones summarised, cleared by
    /// `twip-rig clean`; foreign ones with owner, path and the command that clears them), and
    /// rig.out_dir (writable, room for the configured run). Each line is ok, warning or error
    /// with what to do.
    Doctor(DoctorArgs),
    /// Remove this user's stale rig files; with --all also what rigs not running keep by design.
    ///
    /// Stale: what no run uses again (the files of processes that did not end cleanly, of a rig's
    /// older tokens, of older versions). Kept by design: each rig's 16-byte node-id file in
    /// /dev/shm, its directory and iceoryx2 root, which its next run reuses. Never a file of a rig
    /// one of whose processes runs (its lease, set-up lock or a role claim is held, or a live
    /// process uses the file), never another user's. Prints what it removed.
    Clean(CleanArgs),
    /// Sweep launch-file keys over a grid, each point a lockstep run, on all cores.
    ///
    /// `--param KEY=LO:HI:STEP` (once for 1-D, twice for 2-D; `KEY1,KEY2=…` sets several keys
    /// to the same value, e.g. the plant's delay and the design's together). Each point is the
    /// launch file with `--set` and `KEY=value` applied, run like `sim`. Writes sweep.csv,
    /// sweep.md and sweep.png (1-D: the metrics against the key; 2-D: a heatmap of --metric
    /// with the fall boundary). `--find-max KEY --lo A --hi B --tol T` bisects instead for the
    /// largest value that does not fall (the delay margin for plant.input_delay_s), assuming
    /// the run falls above it and stands below it; both brackets are checked.
    Sweep(SweepArgs),
    /// Compare the built-in control laws: a lockstep run of each law at each input delay.
    ///
    /// `--law paper --law lqr --law pid` (the default: all three) at each delay of `--delays`;
    /// each cell is the launch file with `--set`, `controller.law`, and both
    /// `plant.input_delay_s` and `controller.design_delay_s` set to the delay, run like `sim`.
    /// Prints a table (max |φ|, travel, J, chattering, fell) and writes compare.md,
    /// compare.csv and compare.png (the metrics against the delay, a line per law).
    Compare(CompareArgs),
    /// Feed a recorded run's states through the controller again and compare the commands.
    ///
    /// RUN is a run folder (`rig.out_dir`) or its `run.mcap`. The run's own configuration (which
    /// it records) builds the controller; `--with FILE` (a TOML fragment, e.g. from `identify
    /// --out`) and `--set` change it. Each recorded command is recomputed from its recorded state
    /// sample at its recorded instant: with no changes the commands match bit for bit (the first
    /// divergence is reported otherwise); with changes, the difference (RMS, max) and a plot.
    /// Open loop: the states are the recorded ones. `--resimulate` instead runs the lockstep
    /// simulation of the changed configuration from the run's initial state and compares it with
    /// the recorded states. Exit 1 when `--max-diff` is exceeded, or when a replay without
    /// changes is not exact.
    Replay(ReplayArgs),
    /// Fit the plant, its motor torque bias and its input delay τ from a recorded run.
    ///
    /// RUN is a run folder or its `run.mcap` (the simulated plant's or the hardware bridge's).
    /// τ comes from the commands' stamps and the states' answer alone. By default the
    /// `[plant.params]` keys the run separates are fitted (the rest held, with a warning saying
    /// why and what excitation would help); `--params` names the keys. Prints each value with its
    /// standard error and a validation (the lockstep simulation with the run's and the fitted
    /// plant against the recording); writes a `[plant]` block ready to paste (`identified.toml`
    /// in the run folder, or `--out`) and the validation plot. `twip-rig replay RUN --resimulate
    /// --with identified.toml` re-simulates the run with it.
    Identify(IdentifyArgs),
    /// Read or change a live parameter of a running rig (by `rig.name`).
    ///
    /// `param get [KEY]` prints a live parameter's value (all of them without KEY); `param set
    /// KEY=VALUE` changes one: validated exactly as launch.toml is (same ranges, same rules, same
    /// messages) and refused as a whole if invalid; a new design is solved off the control thread
    /// and takes effect at a control period boundary, which the answer names. Each change is an
    /// event of the run (events.csv, run.mcap `/params`, report.md). Exit 1 when refused.
    Param(ParamArgs),
    /// Stop a running rig (by `rig.name`): the plant (or the bridge) goes to zero torque and the
    /// run ends, exit code 37 (`operator_stop`); with `--estop` an emergency stop, 38.
    Stop(StopArgs),
    /// The peer process of `bench`'s transport measurements (started by `bench`, not by hand).
    #[command(hide = true)]
    BenchPeer(BenchPeerArgs),
    /// Latency benchmarks: transport, loop timing, end to end, compute; each against a baseline.
    ///
    /// transport: the rig's samples between two processes over iceoryx2 (busy poll and event
    /// wake-up) against a Unix domain socket and UDP on loopback, and payloads of 64 B to 64 KiB.
    /// loop: the controller's fixed-period loop at 1-10 kHz against a bare absolute-deadline
    /// sleep, with and without SCHED_FIFO and pinning, optionally under load, and cyclictest.
    /// end-to-end: sensor-to-actuation beyond τ in the full rig. compute: the cores' step costs.
    /// Writes bench.csv (one row per series), bench.json and PNG plots to --out.
    Bench(BenchArgs),
    /// Run the emulated microcontroller (the TWIP model behind the serial protocol) on a PTY.
    ///
    /// Creates a pseudo-terminal, links it at `emulator.link` (or --link), prints its path, and
    /// answers on it as a real device would (docs/serial-protocol.md): IMU and wheel samples,
    /// status, pongs, the device watchdog; faults on request (`emulator.fault`). Point
    /// `plant.hardware.port` at it and launch with `plant.backend=hardware`.
    Emulate(EmulateArgs),
    /// Real hardware tools.
    Hw(HwArgs),
}

/// `emulate`.
#[derive(Debug, Args)]
pub struct EmulateArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Where to link the pseudo-terminal (default: `emulator.link`).
    #[arg(long, value_name = "PATH")]
    pub link: Option<PathBuf>,
}

/// `hw`.
#[derive(Debug, Args)]
pub struct HwArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: HwCommand,
}

/// `hw` subcommands.
#[derive(Debug, Subcommand)]
pub enum HwCommand {
    /// Ask the device on a serial port who it is; print its rates and live values (never arms).
    Probe(ProbeArgs),
}

/// `hw probe`.
#[derive(Debug, Args)]
pub struct ProbeArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// The serial port (default: `plant.hardware.port`).
    #[arg(long, value_name = "PORT")]
    pub port: Option<PathBuf>,
    /// The baud rate (default: `plant.hardware.baud`).
    #[arg(long)]
    pub baud: Option<u32>,
    /// How long to listen, s.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    /// Probe a CAN bus instead: `slcan:/dev/ttyACM0` or `socketcan:can0`; lists the nodes heard.
    #[arg(long, value_name = "INTERFACE")]
    pub can: Option<String>,
    /// The CAN bit rate (default: `plant.hardware.can.bit_rate`).
    #[arg(long)]
    pub bit_rate: Option<u32>,
}

/// The launch file and overrides, shared by every subcommand.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// The launch file.
    #[arg(long, short = 'c', value_name = "FILE", default_value = "launch.toml")]
    pub config: PathBuf,
    /// Override one key of the launch file: `dotted.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// `launch`.
#[derive(Debug, Args)]
pub struct LaunchArgs {
    /// The launch file (also accepted as `--config FILE`).
    #[arg(value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// Trace every cycle's stages of every process for the first N seconds into the run
    /// folder's `trace.json` (Perfetto); the same as `--set rig.trace_s=N`.
    #[arg(long, value_name = "N")]
    pub trace: Option<f64>,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
}

/// `monitor`.
#[derive(Debug, Args)]
pub struct MonitorArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Monitor a rig on another host through `twip-rig tunnel --remote` (no role, publishes
    /// nothing).
    #[arg(long)]
    pub remote: bool,
}

/// `tunnel`.
#[derive(Debug, Args)]
// Without the `remote` feature the command only says how to build it.
#[cfg_attr(not(feature = "remote"), allow(dead_code))]
pub struct TunnelArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// A Zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh endpoint to connect to, e.g. `tcp/192.168.1.20:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// This host is the remote end (the laptop): the tunnel holds the rig's roles here for the
    /// samples it brings in, for `twip-rig monitor --remote`.
    #[arg(long)]
    pub remote: bool,
    /// Zenoh multicast scouting (default: off when an endpoint or a Zenoh config is given, on
    /// otherwise: then every tunnel on the network finds every other).
    #[arg(long, value_name = "true|false")]
    pub multicast_scouting: Option<bool>,
    /// A Zenoh configuration file (JSON5); the flags above are applied on top of it.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Propagation period, µs (the tunnel also wakes at once on every arrival from the peers).
    #[arg(long, default_value_t = 1000)]
    pub poll_us: u64,
    /// Discovery period (the domain's services and the peers' offers), ms.
    #[arg(long, default_value_t = 100)]
    pub discovery_ms: u64,
}

/// `plant`, `controller`.
#[derive(Debug, Args)]
pub struct ServiceArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
}

/// `design`.
#[derive(Debug, Args)]
pub struct DesignArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Output folder (default: `rig.out_dir` of the launch file).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `paper`.
#[derive(Debug, Args)]
pub struct PaperArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Output folder (default: `paper` beside `rig.out_dir`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `doctor`.
#[derive(Debug, Args)]
pub struct DoctorArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// Print JSON (for scripts) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `clean`.
#[derive(Debug, Args)]
pub struct CleanArgs {
    /// Also the files rigs not running keep by design (node-id file, directory, iceoryx2 root).
    #[arg(long)]
    pub all: bool,
    /// Only this rig's files (repeatable); every rig of this user's without it.
    #[arg(long = "rig", value_name = "NAME")]
    pub rigs: Vec<String>,
}

/// `identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// The run folder or its `run.mcap`.
    #[arg(value_name = "RUN")]
    pub run: PathBuf,
    /// The keys to fit, comma-separated or repeated (`input_delay_s`, `torque_bias_nm`,
    /// `com_height_m`, `body_inertia_kg_m2`, `wheel_inertia_kg_m2`, `body_mass_kg`, ...).
    #[arg(long = "params", value_name = "KEYS")]
    pub params: Vec<String>,
    /// Change a key of the run's configuration before the fit: `dotted.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// The launch file of a run recorded by an older build that kept no configuration.
    #[arg(long, short = 'c', value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// What the fit starts from and compares with: `model` (what the controller was designed on:
    /// `[model]`, `controller.design_delay_s`, no bias) or `run` (the run's `[plant]`).
    #[arg(long, value_enum, default_value = "model")]
    pub start: twip_rig::identify::Start,
    /// Where the `[plant]` block goes (default: `identified.toml` in the run folder).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `param`.
#[derive(Debug, Args)]
pub struct ParamArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// The rig (default: `rig.name` of the launch file).
    #[arg(long, value_name = "NAME")]
    pub rig: Option<String>,
    /// What to do.
    #[command(subcommand)]
    pub command: ParamCommand,
}

/// `param` subcommands.
#[derive(Debug, Subcommand)]
pub enum ParamCommand {
    /// Print a live parameter's value, or every live parameter without KEY.
    Get {
        /// The dotted key, e.g. `controller.q`.
        key: Option<String>,
    },
    /// Change a live parameter: `KEY=VALUE` as `--set` takes it.
    Set {
        /// `dotted.key=value`, e.g. `controller.switching=false`.
        #[arg(value_name = "KEY=VALUE")]
        assignment: String,
    },
}

/// `stop`.
#[derive(Debug, Args)]
pub struct StopArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// The rig (default: `rig.name` of the launch file).
    #[arg(long, value_name = "NAME")]
    pub rig: Option<String>,
    /// An emergency stop: zero torque at once, the bridge disarms.
    #[arg(long)]
    pub estop: bool,
}

/// `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run folder or its `run.mcap`.
    #[arg(value_name = "RUN")]
    pub run: PathBuf,
    /// Change one key of the run's configuration: `dotted.key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// A TOML fragment of keys to change (repeatable; before the `--set`s).
    #[arg(long = "with", value_name = "FILE")]
    pub fragments: Vec<PathBuf>,
    /// The launch file of a run recorded by an older build that kept no configuration.
    #[arg(long, short = 'c', value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Re-simulate (closed loop, lockstep) instead of replaying the recorded states.
    #[arg(long)]
    pub resimulate: bool,
    /// Fail (exit 1) when some |replayed − recorded| command exceeds this, N·m.
    #[arg(long, value_name = "NM")]
    pub max_diff: Option<f64>,
    /// Print JSON (for scripts) instead of text.
    #[arg(long)]
    pub json: bool,
    /// Where the plot goes (default: `replay/` in the run folder).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// A sweep axis: `KEY[,KEY…]=LO:HI:STEP` (once or twice).
    #[arg(long = "param", value_name = "KEYS=LO:HI:STEP", required_unless_present = "find_max")]
    pub params: Vec<String>,
    /// Bisect for the largest value of KEY[,KEY…] that does not fall, instead of a grid.
    #[arg(long = "find-max", value_name = "KEYS", conflicts_with = "params", requires_all = ["lo", "hi"])]
    pub find_max: Option<String>,
    /// --find-max: the lower bracket (must not fall).
    #[arg(long, allow_hyphen_values = true)]
    pub lo: Option<f64>,
    /// --find-max: the upper bracket (must fall).
    #[arg(long, allow_hyphen_values = true)]
    pub hi: Option<f64>,
    /// --find-max: the bracket width to stop at.
    #[arg(long, default_value_t = 0.001)]
    pub tol: f64,
    /// The metric a 2-D sweep's heatmap shows.
    #[arg(long, value_enum, default_value = "phi-max")]
    pub metric: twip_lockstep::sweep::Metric,
    /// Threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Output folder (default: `sweep` beside `rig.out_dir`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// A law to compare: paper, lqr or pid (repeatable; default: all three).
    #[arg(long = "law", value_name = "LAW")]
    pub laws: Vec<String>,
    /// The input delays, s, comma-separated.
    #[arg(long, value_name = "S,S,…", default_value = twip_rig::compare::DEFAULT_DELAYS)]
    pub delays: String,
    /// Threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Output folder (default: `compare` beside `rig.out_dir`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `bench-peer`.
#[derive(Debug, Args)]
pub struct BenchPeerArgs {
    /// Arguments from the benchmark that started this peer.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// `bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub config: ConfigArgs,
    /// A few repetitions only (seconds, for tests).
    #[arg(long)]
    pub quick: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Only these groups (repeatable; default: all).
    #[arg(long = "only", value_enum)]
    pub groups: Vec<twip_bench::Group>,
    /// Also measure the loops under a CPU load the bench starts and stops itself.
    #[arg(long)]
    pub load: bool,
    /// Output folder (default: `bench` beside `rig.out_dir`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}
