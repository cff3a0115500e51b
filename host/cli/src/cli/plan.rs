//! `apache-head plan`: risk-based scan plan from a recorded point cloud (PLY or PCD).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use apache_analysis::planning::{
    angles_of, build_risk_map, coverage, grid_from_points, plan_raster, plan_regions, read_points,
    render, segment_cloud, PlannerConfig, PtuLimits, Risk, RiskPlan, Window,
};
use serde::Serialize;

/// Arguments of `apache-head plan`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Point cloud in the head frame: PCD (`.pcd`: ascii, binary, binary_compressed) or PLY
    /// (ascii, binary little- or big-endian).
    #[arg(long)]
    pub cloud: PathBuf,
    /// Print the machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
    /// Directory for pictures and reports (risk map, labelled cloud, plan and report JSON).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Inspection window `pan0,pan1,tilt0,tilt1` in degrees (default: the cloud's extent).
    #[arg(long, value_parser = parse_window, allow_hyphen_values = true)]
    pub window: Option<Window>,
    /// Grid step in degrees (default: inferred from the cloud's angular spacing).
    #[arg(long, value_parser = crate::args::positive)]
    pub step: Option<f64>,
    /// Planner configuration (TOML, `PlannerConfig` fields; missing keys take defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn parse_window(s: &str) -> Result<Window, String> {
    let [p0, p1, t0, t1] = crate::args::window(s)?;
    let w = Window {
        pan_deg: [p0, p1],
        tilt_deg: [t0, t1],
    };
    w.validate().map_err(|e| e.to_string())?;
    Ok(w)
}

#[derive(Serialize)]
struct JPlane {
    normal: [f64; 3],
    d: f64,
    inliers: usize,
}

#[derive(Serialize)]
struct JCyl {
    point: [f64; 3],
    axis: [f64; 3],
    radius: f64,
    inliers: usize,
}

#[derive(Serialize)]
struct JRegion {
    risk: Risk,
    cells: usize,
    area_deg2: f64,
}

#[derive(Serialize)]
struct JPlan {
    lines: usize,
    estimated_time_s: f64,
    lower_bound_s: f64,
    plan_efficiency: f64,
}

impl JPlan {
    fn of(p: &apache_analysis::planning::Plan) -> Self {
        Self {
            lines: p.lines,
            estimated_time_s: p.estimated_time_s,
            lower_bound_s: p.lower_bound_s,
            plan_efficiency: p.efficiency(),
        }
    }
}

/// Pan and tilt extent of the points, degrees.
fn extent(points: &[[f64; 3]]) -> Option<Window> {
    let mut w: Option<Window> = None;
    for &p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        let (pan, tilt, r) = angles_of(p);
        if r <= 1e-9 {
            continue;
        }
        let e = w.get_or_insert(Window {
            pan_deg: [pan, pan],
            tilt_deg: [tilt, tilt],
        });
        e.pan_deg = [e.pan_deg[0].min(pan), e.pan_deg[1].max(pan)];
        e.tilt_deg = [e.tilt_deg[0].min(tilt), e.tilt_deg[1].max(tilt)];
    }
    w
}

/// "N % less" or "N % more": a risk plan longer than the raster is never "negative % less".
fn comparison(plan_s: f64, raster_s: f64) -> String {
    let pct = 100.0 * (1.0 - plan_s / raster_s.max(1e-9));
    if pct >= 0.0 {
        format!("{pct:.0} % less")
    } else {
        format!("{:.0} % more", -pct)
    }
}

#[derive(Serialize)]
struct JTiming {
    segmentation: f64,
    planning: f64,
}

#[derive(Serialize)]
struct Summary {
    planes: Vec<JPlane>,
    cylinders: Vec<JCyl>,
    out_of_range: usize,
    unknown: usize,
    regions: Vec<JRegion>,
    plan: JPlan,
    raster: JPlan,
    /// Coverage of the risk plan's regions, then of the raster baseline (`"raster"`).
    coverage: JCoverage,
    /// Why the raster was planned instead of the risk plan, if it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    fallback: Option<String>,
    timing_ms: JTiming,
}

#[derive(Serialize)]
struct JCoverage {
    regions: Vec<coverage::RegionCoverage>,
    raster: Vec<coverage::RegionCoverage>,
}

/// Runs `apache-head plan`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let _span = tracing::info_span!("plan", cloud = %args.cloud.display()).entered();
    let cfg: PlannerConfig = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => PlannerConfig::default(),
    };
    cfg.validate().context("planner configuration")?;
    let limits = PtuLimits::default();
    let points = read_points(&args.cloud)
        .with_context(|| format!("reading point cloud {}", args.cloud.display()))?;
    if let Some(w) = args.window {
        if w.clipped_to(&limits).is_err() {
            bail!(
                "the window pan {:.1}..{:.1}°, tilt {:.1}..{:.1}° lies outside the PTU's soft \
                 limits (pan {:.0}..{:.0}°, tilt {:.0}..{:.0}°)",
                w.pan_deg[0],
                w.pan_deg[1],
                w.tilt_deg[0],
                w.tilt_deg[1],
                limits.pan_deg[0],
                limits.pan_deg[1],
                limits.tilt_deg[0],
                limits.tilt_deg[1]
            );
        }
    }
    let (grid, cloud) = grid_from_points(&points, args.window, args.step, &cfg)
        .context("binning the cloud into a pan/tilt grid")?;
    if cloud.points.is_empty() {
        let w = grid.window();
        let spans = extent(&points).map_or_else(
            || "has no usable point".to_owned(),
            |e| {
                format!(
                    "spans pan {:.1}..{:.1}°, tilt {:.1}..{:.1}°",
                    e.pan_deg[0], e.pan_deg[1], e.tilt_deg[0], e.tilt_deg[1]
                )
            },
        );
        bail!(
            "the window pan {:.1}..{:.1}°, tilt {:.1}..{:.1}° holds no point of the cloud \
             (the cloud {spans}): nothing to plan",
            w.pan_deg[0],
            w.pan_deg[1],
            w.tilt_deg[0],
            w.tilt_deg[1]
        );
    }
    tracing::info!(
        points = points.len(),
        in_range = cloud.points.len(),
        cols = grid.cols,
        rows = grid.rows,
        step = grid.step_deg,
        "grid"
    );
    let t0 = Instant::now();
    let segmentation = segment_cloud(&cloud, &grid, &cfg);
    let t1 = Instant::now();
    let risk_map = build_risk_map(&grid, &segmentation, &cfg);
    let plan = plan_regions(&risk_map, &cfg, &limits).context("planning")?;
    let t2 = Instant::now();
    let window = grid.window();
    let hi = cfg.level(Risk::High).context("high-risk level")?;
    let raster = plan_raster(&window, &hi, &limits).context("raster baseline")?;
    // A risk plan is never longer than the raster with the high-risk spacing over the same
    // window: if it would be (labels that fragment the window into many small regions), the
    // raster is the plan.
    let fallback = apache_analysis::planning::fallback_reason(&plan, &raster);
    let plan = if fallback.is_some() {
        raster.clone()
    } else {
        plan
    };
    let rp = RiskPlan {
        plan,
        segmentation,
        risk_map,
    };
    let summary = Summary {
        planes: rp
            .segmentation
            .planes
            .iter()
            .map(|p| JPlane {
                normal: p.normal,
                d: p.d,
                inliers: p.inliers,
            })
            .collect(),
        cylinders: rp
            .segmentation
            .cylinders
            .iter()
            .map(|c| JCyl {
                point: c.point,
                axis: c.axis,
                radius: c.radius,
                inliers: c.inliers,
            })
            .collect(),
        out_of_range: rp.risk_map.out_of_range,
        unknown: rp.risk_map.unknown,
        regions: rp
            .plan
            .regions
            .iter()
            .map(|r| JRegion {
                risk: r.risk,
                cells: r.cells,
                area_deg2: r.area_deg2,
            })
            .collect(),
        plan: JPlan::of(&rp.plan),
        raster: JPlan::of(&raster),
        coverage: JCoverage {
            regions: coverage::coverage(&rp.plan, Some(&grid), &cfg),
            raster: coverage::coverage(&raster, Some(&grid), &cfg),
        },
        fallback: fallback.clone(),
        timing_ms: JTiming {
            segmentation: (t1 - t0).as_secs_f64() * 1e3,
            planning: (t2 - t1).as_secs_f64() * 1e3,
        },
    };
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        render::write_risk_map_png(
            &dir.join("risk_map.png"),
            &rp,
            &render::PictureContext::default(),
        )
        .context("risk map PNG")?;
        coverage::write_coverage_png(&dir.join("coverage.png"), &rp.plan, &window, &cfg)
            .context("coverage PNG")?;
        render::write_labelled_ply(&dir.join("labelled.ply"), &rp).context("labelled PLY")?;
        render::write_json(&dir.join("plan.json"), &rp.plan).context("plan JSON")?;
        render::write_json(&dir.join("raster_plan.json"), &raster).context("raster JSON")?;
        render::write_json(&dir.join("report.json"), &summary).context("report JSON")?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{} points, grid {}x{} at {:.2}°: {} planes, {} cylinders, {} regions",
            points.len(),
            grid.cols,
            grid.rows,
            grid.step_deg,
            summary.planes.len(),
            summary.cylinders.len(),
            summary.regions.len()
        );
        if let Some(why) = &fallback {
            println!("{why}");
        }
        println!(
            "risk plan: {} lines, {:.1} s (lower bound {:.1} s, efficiency {:.2}); raster: {} \
             lines, {:.1} s ({})",
            summary.plan.lines,
            summary.plan.estimated_time_s,
            summary.plan.lower_bound_s,
            summary.plan.plan_efficiency,
            summary.raster.lines,
            summary.raster.estimated_time_s,
            comparison(
                summary.plan.estimated_time_s,
                summary.raster.estimated_time_s
            )
        );
    }
    Ok(())
}
