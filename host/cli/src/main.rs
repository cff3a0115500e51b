//! `apache-head`: the sensor-head daemon and its offline tools (plan, fusion, demo).

use apache_host::cli;
use clap::{Parser, Subcommand};

/// The Apache gas-inspection head: daemon, planner and fusion tools.
#[derive(Parser, Debug)]
#[command(name = "apache-head", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the daemon against real (or simulated) devices.
    Run(cli::run::Args),
    /// Full inspection of a scene against the built-in simulator: raster vs. risk-based.
    Demo(cli::demo::Args),
    /// Plan a risk-based scan from a recorded point cloud.
    Plan(cli::plan::Args),
    /// Map a depth image onto a thermal image (calibrated projection).
    Project(cli::project::Args),
    /// Register a thermal image to a visual image by edge-based mutual information.
    Register(cli::register::Args),
    /// Rebuild a job's gas image, leaks and report from its recording (MCAP).
    Replay(cli::replay::Args),
    /// Print or check the daemon configuration.
    Config(cli::config::Args),
}

fn main() -> anyhow::Result<()> {
    let cli: Cli = apache_host::args::parse("apache-head");
    apache_host::init_tracing("warn");
    match cli.command {
        Command::Run(args) => cli::run::run(args),
        Command::Demo(args) => cli::demo::run(args),
        Command::Plan(args) => cli::plan::run(args),
        Command::Project(args) => cli::project::run(args),
        Command::Register(args) => cli::register::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Config(args) => cli::config::run(args),
    }
}
