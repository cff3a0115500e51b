//! The demo's thermal stage (docs/thermal.md): render the scene's camera views, map depth
//! onto thermal, label the pixels by the planning segmentation, detect cold spots on pipes,
//! and confirm each candidate with a gas scan on a fresh world.

use anyhow::{bail, Context};
use apache_analysis::fusion::calib::{load_camera, load_extrinsics};
use apache_analysis::fusion::images::{
    ironbow, load_depth_png, load_thermal, quantile_range, save_rgb_png,
};
use apache_analysis::fusion::labels::{labels_from_points, SegmentLabelOptions};
use apache_analysis::fusion::leak::{
    detect_leaks_detailed, LeakInput, LeakOptions, LABEL_PIPE, LABEL_PLANE,
};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use apache_analysis::fusion::pictures::{draw_view, ViewPicture};
use apache_analysis::fusion::LeakCandidate;
use apache_analysis::plot::DEFAULT_WIDTH;
use apache_hil_sim::render::{render_scene, RenderConfig};
use apache_hil_sim::scene::Scene;
use apache_protocol::planner::ConfirmRequest;
use tracing::Instrument;

use super::inspect::{copy_products, daemon_config, finish_job, fresh_setup, start_daemon};
use super::Args;

/// One candidate with the outcome of its confirming scan.
#[derive(Debug, Clone)]
pub struct Confirmed {
    /// The thermal candidate (head frame).
    pub candidate: LeakCandidate,
    /// World position of the cold spot, m.
    pub position_m: [f64; 3],
    /// Index of the rendered view it was found in.
    pub view: usize,
    /// The confirm job's id.
    pub job_id: u32,
    /// Whether the confirming gas scan found gas there.
    pub confirmed: bool,
    /// Largest column above background in the confirming scan, ppm·m.
    pub peak_ppm_m: f64,
    /// Gas scan time of the confirm job, simulated s.
    pub scan_time_s: f64,
}

/// What the thermal stage found.
#[derive(Debug, Clone, Default)]
pub struct Thermal {
    /// Candidates in the order of their confirm jobs (coldest first per view).
    pub candidates: Vec<Confirmed>,
    /// Views rendered.
    pub views: usize,
    /// Depth pixels labelled pipe by the segmentation, over all views.
    pub pipe_px: usize,
}

impl Thermal {
    /// Total gas scan time of the confirm jobs, simulated s.
    pub fn confirm_scan_time_s(&self) -> f64 {
        // A fold from +0.0: `sum()` of no floats is -0.0, which prints as "-0.0".
        self.candidates.iter().fold(0.0, |t, c| t + c.scan_time_s)
    }
}

/// Runs the stage; pictures go to `--out`/thermal.
pub fn run(scene: &Scene, args: &Args) -> anyhow::Result<Thermal> {
    let _span = tracing::info_span!("demo", strategy = "thermal").entered();
    let dir = args.out.join("thermal");
    let cfg = RenderConfig {
        seed: args.seed,
        ..RenderConfig::default()
    };
    let out = render_scene(scene, &dir, &cfg)
        .with_context(|| format!("cannot render the scene into {}", dir.display()))?;
    let dc = load_camera(&out.depth_camera).context("reading the rendered depth camera")?;
    let tc = load_camera(&out.thermal_camera).context("reading the rendered thermal camera")?;
    let t = load_extrinsics(&out.extrinsics).context("reading the rendered extrinsics")?;
    let mapper = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
        .context("preparing the depth -> thermal mapping")?;
    let head = daemon_config(scene, dir.clone()).head;
    let mut found: Vec<(usize, LeakCandidate)> = Vec::new();
    let mut result = Thermal {
        views: out.views.len(),
        ..Thermal::default()
    };
    for (vi, view) in out.views.iter().enumerate() {
        let depth = load_depth_png(&view.depth).context("reading the rendered depth")?;
        let thermal = load_thermal(&view.thermal).context("reading the rendered thermal image")?;
        let m = mapper
            .map(&depth, &thermal)
            .context("mapping depth onto thermal")?;
        let (labels, summary) = labels_from_points(
            m.width,
            m.height,
            &m.point_d,
            &view.t_head_depth,
            &SegmentLabelOptions::default(),
        )
        .context("segmenting the depth view")?;
        result.pipe_px += labels.iter().filter(|&&l| l == LABEL_PIPE).count();
        tracing::info!(view = vi, ?summary, "segmentation labels");
        let opts = LeakOptions {
            camera_pose_head: view.t_head_depth,
            ..LeakOptions::default()
        };
        let det = detect_leaks_detailed(&LeakInput::from_mapping(&m, &labels), &opts)
            .context("thermal leak indication")?;
        let stem = format!("view{vi}");
        let markers: Vec<([f64; 2], String)> = det
            .iter()
            .enumerate()
            .map(|(i, d)| {
                (
                    [d.candidate.pan_deg, d.candidate.tilt_deg],
                    format!("{}: ΔT {:.1} K", i + 1, d.candidate.delta_k),
                )
            })
            .collect();
        let range =
            |v: &[f32]| quantile_range(v, 0.01, 0.99).map(|(a, b)| (f64::from(a), f64::from(b)));
        let overlay = m.overlay_rgb(&depth);
        let picture = ViewPicture {
            title: "Thermal overlay on the depth view".into(),
            subtitle: format!("scene {} · view {vi} · seed {}", scene.name, args.seed),
            rgb: &overlay,
            camera: &dc,
            t_head_camera: view.t_head_depth,
            temperature_c: range(&m.temp_c),
            markers: markers.clone(),
            notes: vec![
                "colours: 1-99 % of the pixels".into(),
                "grey: depth without temperature".into(),
                "black: no depth return".into(),
            ],
        };
        draw_view(&picture, DEFAULT_WIDTH)
            .context("drawing the thermal overlay")?
            .0
            .save(dir.join(format!("{stem}_overlay.png")))
            .context("writing the thermal overlay")?;
        save_rgb_png(
            &dir.join(format!("{stem}_segmentation.png")),
            m.width,
            m.height,
            label_rgb(&labels),
        )?;
        let ironbow_img = ironbow_rgb(&thermal.data);
        let t_head_thermal =
            view.t_head_depth * t.try_inverse().context("the extrinsics have no inverse")?;
        let picture = ViewPicture {
            title: "Thermal image (ironbow)".into(),
            subtitle: format!("scene {} · view {vi} · seed {}", scene.name, args.seed),
            rgb: &ironbow_img,
            camera: &tc,
            t_head_camera: t_head_thermal,
            temperature_c: range(&thermal.data),
            markers,
            notes: vec!["colours: 1-99 % of the pixels".into()],
        };
        draw_view(&picture, DEFAULT_WIDTH)
            .context("drawing the ironbow image")?
            .0
            .save(dir.join(format!("{stem}_thermal_ironbow.png")))
            .context("writing the ironbow image")?;
        found.extend(det.into_iter().map(|d| (vi, d.candidate)));
    }
    let cands: Vec<LeakCandidate> = found.iter().map(|(_, c)| c.clone()).collect();
    let path = dir.join("candidates.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&crate::cli::project::candidates_file(&cands))? + "\n",
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    if found.is_empty() {
        return Ok(result);
    }
    let reports = confirm_on_fresh_runtime(scene, args, &cands)?;
    for (((view, candidate), report), job_id) in found.into_iter().zip(reports).zip(1u32..) {
        result.candidates.push(Confirmed {
            position_m: head.to_world(candidate.position_head_m),
            candidate,
            view,
            job_id,
            confirmed: report.confirmed.unwrap_or(false),
            peak_ppm_m: report.peak_ppm_m.unwrap_or(0.0),
            scan_time_s: report.scan_time_s,
        });
    }
    Ok(result)
}

/// One confirm job per candidate, in order, on one fresh world and daemon (paused clock).
fn confirm_on_fresh_runtime(
    scene: &Scene,
    args: &Args,
    cands: &[LeakCandidate],
) -> anyhow::Result<Vec<apache_client::Report>> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .context("cannot start the tokio runtime")?;
    let span = tracing::info_span!("demo", strategy = "confirm");
    rt.block_on(confirm_all(scene, args, cands).instrument(span))
}

async fn confirm_all(
    scene: &Scene,
    args: &Args,
    cands: &[LeakCandidate],
) -> anyhow::Result<Vec<apache_client::Report>> {
    let (cfg, sim, runner) = fresh_setup(scene, args, "thermal")?;
    let data_dir = cfg.data_dir.clone();
    let jobs = async {
        let (daemon, link, client) =
            start_daemon(cfg, sim.ptu, sim.lrf, sim.rmld, None, "confirm").await?;
        let mut reports = Vec::new();
        for (c, job_id) in cands.iter().zip(1u32..) {
            let name = format!("confirm {job_id}");
            let job = client
                .confirm(ConfirmRequest {
                    job_id,
                    center: apache_client::pan_tilt(c.pan_deg, c.tilt_deg)?,
                    // 0: the daemon's configured confirm radius.
                    radius: 0,
                })
                .await
                .with_context(|| format!("the daemon did not start the {name} job"))?;
            let bytes = finish_job(&client, job, &name).await?;
            let report = apache_client::Report::from_json(&bytes)
                .with_context(|| format!("the {name} report is not a report"))?;
            let dest = args.out.join("thermal").join(format!("confirm{job_id}"));
            copy_products(&data_dir.join("jobs").join(job.to_string()), &dest)?;
            std::fs::write(dest.join("report.json"), &bytes)
                .with_context(|| format!("cannot write {}", dest.display()))?;
            reports.push(report);
        }
        drop(client);
        link.abort();
        daemon.shutdown().await;
        anyhow::Ok(reports)
    };
    let reports = tokio::select! {
        r = jobs => r?,
        _ = runner.run() => bail!("the simulation stopped during the confirm runs"),
    };
    drop(sim.control);
    Ok(reports)
}

/// Segmentation labels as colours: pipes yellow, planes grey, nothing black.
fn label_rgb(labels: &[u8]) -> Vec<u8> {
    labels
        .iter()
        .flat_map(|&l| match l {
            LABEL_PIPE => [230, 190, 40],
            LABEL_PLANE => [140, 140, 140],
            _ => [0, 0, 0],
        })
        .collect()
}

/// A thermal image in the ironbow palette, scaled to its 1-99 % range.
fn ironbow_rgb(temp_c: &[f32]) -> Vec<u8> {
    let (lo, hi) = quantile_range(temp_c, 0.01, 0.99).unwrap_or((0.0, 1.0));
    let span = (hi - lo).max(1e-3);
    temp_c
        .iter()
        .flat_map(|&t| ironbow(((t - lo) / span).clamp(0.0, 1.0)))
        .collect()
}
