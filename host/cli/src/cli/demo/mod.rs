//! `apache-head demo`: the whole inspection of a scene, raster vs. risk-based, in simulated time.
//!
//! Everything runs in this process on one current-thread tokio runtime with the clock paused:
//! the `apache_hil_sim` world (the real PTU firmware on the simulated plant, the LRF, the
//! RMLD and the depth camera) behind in-memory byte streams that carry exactly the bytes of the serial ports, the
//! daemon on top of them, and a [`PlannerClient`](apache_client::PlannerClient) over an
//! in-memory planner link. With the clock paused, tokio jumps straight to the next timer
//! whenever every task waits, so a multi-minute inspection takes seconds of wall time and the
//! result does not depend on the machine's load.
//!
//! The two runs ([`inspect`]) use fresh worlds with the same seed, so both start from the same
//! state. The comparison ([`output`]: the JSON of `docs/contracts.md` or a table) is
//! built from the two jobs' `report.json`, fetched over the planner link like any planner
//! would.
//!
//! A third stage follows ([`thermal`], docs/thermal.md): hil-sim renders the RGB-D and thermal
//! views of the scene at the inspection centre, the depth is mapped onto the thermal image,
//! the pixels are labelled by the planning segmentation, cold spots on pipes become "leak
//! suspected" candidates, and each candidate gets a confirming gas scan (`confirm` job) on a
//! fresh world, as a mission planner would order it. Its results are the optional `thermal`
//! key of the JSON.

pub mod inspect;
pub mod output;
pub mod thermal;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use apache_hil_sim::scene::Scene;

use inspect::Kind;
use output::DemoReport;

/// Arguments of `apache-head demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene file (TOML), or `paper-lab` for the built-in reference scene.
    #[arg(long, default_value = "paper-lab")]
    pub scene: String,
    /// Directory receiving raster/, risk/ (pictures, plan and reports) and demo.json.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Print exactly one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Seed of the simulated world (noise); both runs use it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Grid step of the risk run's LRF depth scan, degrees. Default: the high-risk line
    /// spacing (1° by default), so the risk map is as fine as the finest scan it selects.
    #[arg(long, value_parser = crate::args::positive)]
    pub depth_resolution: Option<f64>,
    /// Where the risk run's depth map comes from: `auto` (depth camera frames, LRF rows for
    /// what the camera cannot range), `camera` or `lrf` (one LRF sweep per grid row).
    #[arg(long, default_value = "auto", value_parser = ["auto", "camera", "lrf"])]
    pub depth_source: String,
}

impl Args {
    /// The daemon's depth source for the risk run.
    pub fn depth_source(&self) -> apache_daemon::config::DepthSource {
        use apache_daemon::config::DepthSource;
        match self.depth_source.as_str() {
            "camera" => DepthSource::Camera,
            "lrf" => DepthSource::Lrf,
            _ => DepthSource::Auto,
        }
    }
}

/// Runs `apache-head demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let scene = if args.scene == "paper-lab" {
        Scene::paper_lab()
    } else {
        Scene::load(&args.scene).with_context(|| format!("cannot load scene {}", args.scene))?
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let wall = Instant::now();
    let raster = inspect::run_on_fresh_runtime(&scene, Kind::Raster, &args)?;
    let risk = inspect::run_on_fresh_runtime(&scene, Kind::Risk, &args)?;
    let thermal = thermal::run(&scene, &args)?;
    let wall_s = wall.elapsed().as_secs_f64();

    let mut doc = DemoReport::new(&scene, &raster, &risk, &thermal, args.seed, wall_s);
    // The risk job's plan as the daemon wrote it (its efficiency and lower bound).
    let plan_path = args.out.join("risk").join("plan.json");
    let mut plan = None;
    if let Ok(text) = std::fs::read_to_string(&plan_path) {
        let p: apache_analysis::planning::Plan = serde_json::from_str(&text)
            .with_context(|| format!("cannot parse {}", plan_path.display()))?;
        doc.risk.plan_efficiency = p.efficiency();
        doc.risk.lower_bound_s = p.lower_bound_s;
        plan = Some(p);
    }
    // Through `Value`, whose objects keep their keys sorted: demo.json and stdout list the
    // keys in the same order whatever order the structs declare them in.
    let value = serde_json::to_value(&doc)?;
    let path = args.out.join("demo.json");
    std::fs::write(&path, serde_json::to_string_pretty(&value)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    if args.json {
        println!("{value}");
    } else {
        print!(
            "{}",
            output::table(&scene, &raster, &risk, args.seed, wall_s, &args.out)
        );
        if let Some(p) = &plan {
            // The limits the demo's daemon flew with.
            let limits = inspect::daemon_config(&scene, args.out.clone()).limits;
            print!("{}", output::plan_table(p, &limits));
        }
        print!("{}", output::thermal_table(&scene, &thermal, &args.out));
    }
    Ok(())
}
