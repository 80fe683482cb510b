//! The `twip-rig` binary: parses the command line and dispatches to the library.

mod cli;

use anyhow::Context;
use clap::Parser;
use cli::{
    BenchArgs, BenchPeerArgs, CleanArgs, Cli, Command, CompareArgs, ConfigArgs, DesignArgs, DoctorArgs, EmulateArgs,
    HwArgs, HwCommand, IdentifyArgs, LaunchArgs, MonitorArgs, PaperArgs, ParamArgs, ParamCommand, ReplayArgs,
    ServiceArgs, SimArgs, StopArgs, SweepArgs, TunnelArgs,
};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use twip_bench as bench;
use twip_bridge_service as bridge;
use twip_common::exit::RigExit;
use twip_config::Scenario;
use twip_config::hardware::PlantBackend;
use twip_controller_service as controller;
use twip_launcher as launch;
use twip_lockstep::{report, sim, sweep};
use twip_monitor_service as monitor;
use twip_plant_service as plant;
use twip_rig::{compare, doctor, external_sim, identify, operate, paper, replay};

/// Set by Ctrl-C / SIGTERM: every loop checks it and finishes cleanly.
static STOP: AtomicBool = AtomicBool::new(false);

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                // Zenoh (the tunnel's carrier) reports its sessions and links at info level.
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(twip_common::logs::writer)
        // Colours only on a terminal: piped or redirected logs carry no escape codes.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let command = cli.command.unwrap_or_else(|| {
        Command::Launch(LaunchArgs {
            file: None,
            trace: None,
            config: ConfigArgs {
                config: "launch.toml".into(),
                overrides: Vec::new(),
            },
        })
    });
    let result = match command {
        Command::Launch(args) => run_launch(args),
        Command::Plant(args) => run_service(args, "plant"),
        Command::Controller(args) => run_service(args, "controller"),
        Command::Monitor(args) => run_monitor(args),
        Command::Tunnel(args) => run_tunnel(args),
        Command::Design(args) => run_design(args),
        Command::Sim(args) => run_sim(args),
        Command::Paper(args) => run_paper(args),
        Command::Bench(args) => run_bench(args),
        Command::Sweep(args) => run_sweep(args),
        Command::Compare(args) => run_compare(args),
        Command::Replay(args) => run_replay(args),
        Command::Identify(args) => run_identify(args),
        Command::Param(args) => run_param(args),
        Command::Stop(args) => run_stop(args),
        Command::BenchPeer(args) => run_bench_peer(args),
        Command::Doctor(args) => run_doctor(args),
        Command::Clean(args) => run_clean(args),
        Command::Emulate(args) => run_emulate(args),
        Command::Hw(args) => run_hw(args),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            eprintln!("twip-rig: error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn install_stop_handler() -> anyhow::Result<()> {
    ctrlc::set_handler(|| STOP.store(true, Ordering::Relaxed)).context("cannot install the Ctrl-C handler")
}

fn run_launch(args: LaunchArgs) -> anyhow::Result<ExitCode> {
    install_stop_handler()?;
    let file = args.file.unwrap_or(args.config.config);
    let mut overrides = args.config.overrides;
    // After the `--set`s: `--trace` wins (the key's checks apply to it as to any value).
    if let Some(seconds) = args.trace {
        overrides.push(format!("rig.trace_s={seconds}"));
    }
    let outcome = launch::launch(&file, &overrides, &STOP)?;
    Ok(outcome.exit().into())
}

fn run_service(args: ServiceArgs, role: &str) -> anyhow::Result<ExitCode> {
    install_stop_handler()?;
    twip_common::supervision::watch_launcher()?;
    let scenario = load(&args.config)?;
    let code = match role {
        "plant" if scenario.hardware.backend == PlantBackend::Hardware => bridge::run(&scenario, &STOP)?,
        "plant" => plant::run(&scenario, &STOP)?,
        _ => controller::run(&scenario, &STOP)?,
    };
    Ok(code.into())
}

fn run_monitor(args: MonitorArgs) -> anyhow::Result<ExitCode> {
    install_stop_handler()?;
    twip_common::supervision::watch_launcher()?;
    let scenario = load(&args.config)?;
    let outcome = if args.remote {
        monitor::run_remote(&scenario, &STOP)?
    } else {
        monitor::run(&scenario, &STOP)?
    };
    Ok(monitor::exit_of(outcome).into())
}

#[cfg(feature = "remote")]
fn run_tunnel(args: TunnelArgs) -> anyhow::Result<ExitCode> {
    use twip_tunnel as tunnel;
    install_stop_handler()?;
    let scenario = load(&args.config)?;
    let options = tunnel::TunnelOptions {
        listen: args.listen,
        connect: args.connect,
        multicast_scouting: args.multicast_scouting,
        zenoh_config: args.zenoh_config,
        remote: args.remote,
        poll_ns: args.poll_us.saturating_mul(1000),
        discovery_ns: args.discovery_ms.saturating_mul(1_000_000),
    };
    tunnel::run(&scenario.realtime.rig_name, &options, &STOP)?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "remote"))]
fn run_tunnel(_: TunnelArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!(
        "this twip-rig was built without the tunnel: build it with `cargo build --release --features remote` \
         (iceoryx2's link and Zenoh, about 160 more crates)"
    )
}

fn load(args: &ConfigArgs) -> anyhow::Result<Scenario> {
    Ok(Scenario::load(&args.config, &args.overrides)?)
}

fn run_design(args: DesignArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    let design = twip_controller::Design::new(scenario.design)
        .with_context(|| format!("no design for {}", scenario.source.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report::design_json(&design))?);
    } else {
        print!("{}", report::design_text(&design));
    }
    Ok(ExitCode::SUCCESS)
}

/// Refuses `rig.duration_s = 0` for the lockstep commands: until stopped has no end there.
fn needs_a_length(scenario: &Scenario, command: &str) -> anyhow::Result<()> {
    if scenario.until_stopped() {
        anyhow::bail!(
            "{}: rig.duration_s = 0 (until stopped) is for the real-time rig (`twip-rig launch`); `{command}` runs \
             the lockstep simulation, which needs a length: allowed (0, {}] seconds",
            scenario.source.display(),
            twip_config::MAX_DURATION_S
        );
    }
    Ok(())
}

fn run_sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    needs_a_length(&scenario, "sim")?;
    let (run, external_outcome) = match scenario.external {
        Some(_) => match external_sim::run(&scenario)? {
            (Some(run), outcome) => (run, outcome),
            (None, outcome) => return Ok(ExitCode::from(outcome.unwrap_or(RigExit::ExternalFailed))),
        },
        None => (
            sim::run(&scenario).with_context(|| format!("no design for {}", scenario.source.display()))?,
            None,
        ),
    };
    let out_dir = args.out.unwrap_or_else(|| scenario.out_dir.clone());
    let files = report::write_sim_outputs(&run, &out_dir, "sim")?;
    let s = &run.summary;
    if args.json {
        println!("{}", serde_json::to_string_pretty(s)?);
    } else {
        println!(
            "lockstep simulation of {} ({} s)",
            scenario.source.display(),
            s.duration_s
        );
        println!("  max |φ|            {:.4} rad", s.phi_max_rad);
        println!("  travel (max x)     {:.3} m at t = {:.2} s", s.x_peak_m, s.t_x_peak_s);
        println!("  final x            {:.4} m", s.x_final_m);
        println!("  J (eq. 21)         {:.3}", s.cost_j);
        println!(
            "  max |u|            {:.3} N·m ({} saturated steps)",
            s.u_max_abs_nm, s.saturated_steps
        );
        println!(
            "  fell               {}",
            s.fell_at_s.map_or("no".to_string(), |t| format!("yes, at {t:.3} s"))
        );
        for f in files {
            println!("  wrote {}", f.display());
        }
    }
    Ok(match external_outcome {
        Some(outcome) => ExitCode::from(outcome),
        None if s.fell => ExitCode::from(2),
        None => ExitCode::SUCCESS,
    })
}

fn run_paper(args: PaperArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    needs_a_length(&scenario, "paper")?;
    let out_dir = args.out.unwrap_or_else(|| scenario.out_dir.with_file_name("paper"));
    let outcome = paper::reproduce(&scenario, &out_dir)?;
    print!("{}", outcome.markdown);
    println!(
        "\nwrote {} and {} figures to {}",
        outcome.table_path.display(),
        outcome.figures.len(),
        out_dir.display()
    );
    Ok(if outcome.all_passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn run_bench_peer(args: BenchPeerArgs) -> anyhow::Result<ExitCode> {
    bench::transport::peer_main(&args.args)?;
    Ok(ExitCode::SUCCESS)
}

fn run_bench(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    let out_dir = args.out.unwrap_or_else(|| scenario.out_dir.with_file_name("bench"));
    let options = bench::BenchOptions {
        quick: args.quick,
        exe: std::env::current_exe().context("cannot find the twip-rig executable")?,
        run_id: format!("bench{}", std::process::id()),
        scratch: out_dir.join("scratch"),
        with_load: args.load,
    };
    let report = bench::run(&scenario, &options, &args.groups)?;
    let files = bench::write_outputs(&report, &out_dir)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", bench::table(&report));
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_doctor(args: DoctorArgs) -> anyhow::Result<ExitCode> {
    // A launch file that does not load is itself a finding; the machine is checked on the defaults.
    let (scenario, config_error) = match load(&args.config) {
        Ok(s) => (s, None),
        Err(e) => (Scenario::paper(), Some(format!("{e:#}"))),
    };
    let report = doctor::run(&scenario, &args.config.config, config_error);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
    }
    Ok(if report.errors > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn run_clean(args: CleanArgs) -> anyhow::Result<ExitCode> {
    let cleaned = twip_common::shm::leftovers::clean(args.all, &args.rigs);
    print!("{}", cleaned.text());
    Ok(if cleaned.failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn run_sweep(args: SweepArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    needs_a_length(&scenario, "sweep")?;
    let threads = args.threads.unwrap_or_else(sweep::default_threads).max(1);
    if let Some(keys) = &args.find_max {
        let (lo, hi) = (args.lo.unwrap_or(f64::NAN), args.hi.unwrap_or(f64::NAN));
        let mut progress = sweep::terminal_progress("find-max");
        let margin = sweep::find_max(&scenario, keys, lo, hi, args.tol, threads, &mut progress)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&margin)?);
        } else {
            println!(
                "{keys}: largest value that does not fall {} (falls at {}; tolerance {}), {} runs in {:.2} s on {} threads",
                margin.margin,
                margin.falls_at,
                margin.tol,
                margin.probes.len(),
                margin.elapsed_s,
                margin.threads
            );
            if !margin.monotone {
                println!("  warning: a run stood above one that fell; the margin is the first fall's edge");
            }
        }
        return Ok(ExitCode::SUCCESS);
    }
    let axes = args
        .params
        .iter()
        .map(|p| sweep::Axis::parse(p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut progress = sweep::terminal_progress("sweep");
    let result = sweep::run_grid(&scenario, &axes, threads, &mut progress)?;
    let out_dir = args.out.unwrap_or_else(|| scenario.out_dir.with_file_name("sweep"));
    let files = sweep::write_outputs(&result, args.metric, &out_dir)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        print!("{}", sweep::markdown(&result));
        println!(
            "{} points in {:.2} s on {} threads",
            result.points.len(),
            result.elapsed_s,
            result.threads
        );
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_compare(args: CompareArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    needs_a_length(&scenario, "compare")?;
    let laws = if args.laws.is_empty() {
        compare::DEFAULT_LAWS.to_vec()
    } else {
        args.laws
            .iter()
            .map(|l| compare::parse_law(l))
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    let delays = compare::parse_delays(&args.delays)?;
    let threads = args.threads.unwrap_or_else(sweep::default_threads).max(1);
    let result = compare::run(&scenario, &laws, &delays, threads)?;
    let out_dir = args.out.unwrap_or_else(|| scenario.out_dir.with_file_name("compare"));
    let files = compare::write_outputs(&result, &out_dir)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        print!("{}", compare::markdown(&result));
        println!("{} runs in {:.2} s", result.cells.len(), result.elapsed_s);
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The rig a command addresses: `--rig`, else `rig.name` of the launch file.
fn rig_name_of(rig: Option<String>, config: &ConfigArgs) -> anyhow::Result<String> {
    match rig {
        Some(name) => Ok(name),
        None => Ok(load(config)?.realtime.rig_name),
    }
}

fn run_identify(args: IdentifyArgs) -> anyhow::Result<ExitCode> {
    let keys = identify::parse_keys(&args.params)?;
    let changes = replay::Changes {
        overrides: args.overrides,
        fragments: Vec::new(),
        config: args.config,
    };
    let done = identify::run(&args.run, &changes, args.start, &keys, args.out)?;
    for w in &done.warnings {
        println!("warning: {w}");
    }
    print!("{}", done.fit.report());
    println!("\n{}", done.fit.toml_block());
    println!("wrote {}", done.toml_path.display());
    for p in &done.plots {
        println!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn run_param(args: ParamArgs) -> anyhow::Result<ExitCode> {
    let rig = rig_name_of(args.rig, &args.config)?;
    let what = match args.command {
        ParamCommand::Get { key } => operate::Ask::Get(key),
        ParamCommand::Set { assignment } => operate::Ask::set(&assignment)?,
    };
    let reply = operate::run(&rig, &what)?;
    println!("{}", reply.text.text().unwrap_or_default());
    Ok(ExitCode::SUCCESS)
}

fn run_stop(args: StopArgs) -> anyhow::Result<ExitCode> {
    let rig = rig_name_of(args.rig, &args.config)?;
    let reply = operate::run(&rig, &operate::Ask::Stop { emergency: args.estop })?;
    println!("rig {rig:?}: {}", reply.text.text().unwrap_or_default());
    Ok(ExitCode::SUCCESS)
}

fn run_replay(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    if let Some(limit) = args.max_diff
        && !(limit.is_finite() && limit >= 0.0)
    {
        anyhow::bail!("--max-diff {limit}: expected a finite value ≥ 0 N·m");
    }
    let changes = replay::Changes {
        overrides: args.overrides,
        fragments: args.fragments,
        config: args.config,
    };
    let loaded = replay::load(&args.run, &changes)?;
    let folder = loaded.playback.path.parent().unwrap_or(std::path::Path::new("."));
    let out_dir = args.out.unwrap_or_else(|| folder.join("replay"));
    let source = &loaded.source;
    let (mut text, plot, json, passed) = if args.resimulate {
        let r = twip_lockstep::replay::resimulate(&loaded.scenario, &loaded.playback)?;
        let json = replay::ReplayJson {
            source,
            mode: "closed loop (lockstep)",
            replay: None,
            resimulation: Some(&r),
            passed: true,
        };
        let plot = replay::write_resimulation_plot(&r, &out_dir)?;
        (
            replay::resimulation_text(source, &r),
            plot,
            serde_json::to_string_pretty(&json)?,
            true,
        )
    } else {
        let r = twip_lockstep::replay::replay(&loaded.scenario, &loaded.playback)?;
        let passed = match args.max_diff {
            Some(limit) => r.max_abs_diff_nm <= limit,
            None => !source.changes.is_empty() || r.exact(),
        };
        let mut text = replay::replay_text(source, &r);
        if !passed {
            text.push_str(&match args.max_diff {
                Some(limit) => format!(
                    "FAILED: max |Δu| {:.6} N·m > --max-diff {limit} N·m\n",
                    r.max_abs_diff_nm
                ),
                None => "FAILED: the run's own configuration does not reproduce its commands\n".to_owned(),
            });
        }
        let json = replay::ReplayJson {
            source,
            mode: "open loop",
            replay: Some(&r),
            resimulation: None,
            passed,
        };
        let plot = replay::write_replay_plot(&r, &out_dir)?;
        (text, plot, serde_json::to_string_pretty(&json)?, passed)
    };
    text.push_str(&format!("wrote {}\n", plot.display()));
    if args.json {
        println!("{json}");
    } else {
        print!("{text}");
    }
    Ok(if passed { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn run_emulate(args: EmulateArgs) -> anyhow::Result<ExitCode> {
    install_stop_handler()?;
    twip_common::supervision::watch_launcher()?;
    let scenario = load(&args.config)?;
    twip_bridge_service::emulate::run(&scenario, &STOP, args.link.as_deref())?;
    Ok(ExitCode::SUCCESS)
}

fn run_hw(args: HwArgs) -> anyhow::Result<ExitCode> {
    install_stop_handler()?;
    match args.command {
        HwCommand::Probe(p) => {
            let scenario = load(&p.config)?;
            match &p.can {
                Some(interface) => {
                    bridge::probe::run_can(&scenario, interface, p.bit_rate, p.seconds, &STOP)?;
                }
                None => {
                    bridge::probe::run(&scenario, p.port.as_deref(), p.baud, p.seconds, &STOP)?;
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
