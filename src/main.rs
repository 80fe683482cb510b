//! The `twip-rig` binary: parses the command line and dispatches to the library.

mod cli;

use anyhow::Context;
use clap::Parser;
use cli::{BenchArgs, Cli, Command, ConfigArgs, DesignArgs, PaperArgs, SimArgs};
use std::process::ExitCode;
use twip_rig::config::Scenario;
use twip_rig::{bench, paper, report, sim};

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let command = cli.command.unwrap_or_else(|| {
        Command::Sim(SimArgs {
            config: ConfigArgs {
                config: "launch.toml".into(),
                overrides: Vec::new(),
            },
            json: false,
            out: None,
        })
    });
    let result = match command {
        Command::Design(args) => run_design(args),
        Command::Sim(args) => run_sim(args),
        Command::Paper(args) => run_paper(args),
        Command::Bench(args) => run_bench(args),
    };
    match result {
        Ok(code) => code,
        Err(error) => {
            eprintln!("twip-rig: error: {error:#}");
            ExitCode::FAILURE
        }
    }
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

fn run_sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    let run = sim::run(&scenario).with_context(|| format!("no design for {}", scenario.source.display()))?;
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
    Ok(if s.fell { ExitCode::from(2) } else { ExitCode::SUCCESS })
}

fn run_paper(args: PaperArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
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

fn run_bench(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let scenario = load(&args.config)?;
    let results = bench::run(&scenario, args.quick)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print!("{}", bench::table(&results));
    }
    Ok(ExitCode::SUCCESS)
}
