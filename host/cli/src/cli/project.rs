//! `apache-head project`: maps a depth image onto a thermal image and,
//! with `--candidates`, looks for cold spots on pipes ("leak suspected"): the
//! pipe pixels come from `--labels` or, without it, from the planning segmentation of the
//! depth image (docs/thermal.md).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use apache_analysis::fusion::calib::{load_camera, load_extrinsics, load_rigid};
use apache_analysis::fusion::images::{load_depth, load_thermal, quantile_range, save_f32_tiff};
use apache_analysis::fusion::labels::{labels_from_points, SegmentLabelOptions};
use apache_analysis::fusion::leak::{detect_leaks, LeakInput, LeakOptions};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use apache_analysis::fusion::pictures::{draw_view, ViewPicture};
use apache_analysis::fusion::LeakCandidate;
use apache_analysis::plot::DEFAULT_WIDTH;
use apache_client::{Candidate, CandidatesFile};

/// Arguments of `apache-head project`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Depth image (z-depth): 16-bit PNG in mm (16UC1, 0 = no return) or float TIFF in
    /// metres (32FC1, NaN or 0 = no return).
    #[arg(long)]
    pub depth: PathBuf,
    /// Depth camera intrinsics: ROS CameraInfo (echoed), ost.yaml, OpenCV FileStorage or
    /// Kalibr camchain YAML.
    #[arg(long)]
    pub depth_camera: PathBuf,
    /// Thermal camera intrinsics, in the same layouts.
    #[arg(long)]
    pub thermal_camera: PathBuf,
    /// Extrinsics YAML: `T_thermal_depth` (p_T = T · p_D) as a 4x4 matrix, R/T or a ROS TF.
    #[arg(long)]
    pub extrinsics: PathBuf,
    /// Thermal image: 16-bit Optris PNG or 32-bit float TIFF in °C.
    #[arg(long)]
    pub thermal: PathBuf,
    /// Write `u_d,v_d,depth_m,u_t,v_t,temp_c` for every valid depth pixel.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write cloud.ply, overlay.png and temperature.tiff here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Explicit surface labels: 8-bit PNG of the depth image's size (2 = pipe, as hil-sim
    /// writes them). Default: labels from the segmentation of the depth image.
    #[arg(long, requires = "candidates")]
    pub labels: Option<PathBuf>,
    /// Detect cold spots on pipes and write the candidates (head-frame pan/tilt) as JSON.
    #[arg(long)]
    pub candidates: Option<PathBuf>,
    /// YAML with `T_head_depth` (depth optical frame to head frame), as hil-sim's render
    /// writes per view. Default: the camera at the head origin looking along pan = tilt = 0.
    #[arg(long)]
    pub camera_pose: Option<PathBuf>,
}

/// The candidates file (`--candidates`), read by `apache-ctl confirm --candidates`.
pub fn candidates_file(cands: &[LeakCandidate]) -> CandidatesFile {
    CandidatesFile::new(
        cands
            .iter()
            .map(|c| Candidate {
                pan_deg: c.pan_deg,
                tilt_deg: c.tilt_deg,
                position_head_m: Some(c.position_head_m),
                delta_k: Some(c.delta_k),
                area_px: Some(c.area_px),
            })
            .collect(),
    )
}

/// Runs `apache-head project`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let dc = load_camera(&args.depth_camera).context("reading the depth camera")?;
    let tc = load_camera(&args.thermal_camera).context("reading the thermal camera")?;
    let t = load_extrinsics(&args.extrinsics).context("reading the extrinsics")?;
    let depth = load_depth(&args.depth).context("reading the depth image")?;
    let thermal = load_thermal(&args.thermal).context("reading the thermal image")?;
    let mapper = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
        .context("preparing the depth -> thermal mapping")?;
    let m = mapper
        .map(&depth, &thermal)
        .context("mapping depth onto thermal")?;
    if let Some(path) = &args.csv {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = std::io::BufWriter::new(f);
        m.write_csv(&depth, &mut w)
            .and_then(|_| w.flush())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let pose = match &args.camera_pose {
        Some(p) => load_rigid(p, "T_head_depth").context("reading the camera pose")?,
        None => LeakOptions::default().camera_pose_head,
    };
    let cands = match &args.candidates {
        Some(_) => Some(candidates(&args, &m, &depth, &pose)?),
        None => None,
    };
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        m.write_ply(&dir.join("cloud.ply"))?;
        let overlay = m.overlay_rgb(&depth);
        let markers = cands
            .iter()
            .flatten()
            .enumerate()
            .map(|(i, c)| {
                (
                    [c.pan_deg, c.tilt_deg],
                    format!("{}: ΔT {:.1} K", i + 1, c.delta_k),
                )
            })
            .collect();
        let picture = ViewPicture {
            title: "Thermal overlay on the depth view".into(),
            subtitle: format!("{} · {}", args.depth.display(), args.thermal.display()),
            rgb: &overlay,
            camera: &dc,
            t_head_camera: pose,
            temperature_c: quantile_range(&m.temp_c, 0.01, 0.99)
                .map(|(a, b)| (f64::from(a), f64::from(b))),
            markers,
            notes: vec![
                "colours: 1-99 % of the pixels".into(),
                "grey: depth without temperature".into(),
                "black: no depth return".into(),
            ],
        };
        let path = dir.join("overlay.png");
        draw_view(&picture, DEFAULT_WIDTH)
            .context("drawing the overlay")?
            .0
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        save_f32_tiff(&dir.join("temperature.tiff"), &m.temperature_image())?;
    }
    println!(
        "{} valid depth pixels, {} with a temperature",
        m.valid_count(),
        m.mapped_count()
    );
    if let (Some(path), Some(cands)) = (&args.candidates, &cands) {
        let text = serde_json::to_string_pretty(&candidates_file(cands))? + "\n";
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!(
            "{} leak candidate(s) written to {}",
            cands.len(),
            path.display()
        );
        for c in cands {
            println!(
                "  pan {:8.3}°  tilt {:8.3}°  ΔT {:5.2} K  {} px",
                c.pan_deg, c.tilt_deg, c.delta_k, c.area_px
            );
        }
    }
    Ok(())
}

/// Cold spots on pipes (`--candidates`), pipes from `--labels` or the segmentation.
fn candidates(
    args: &Args,
    m: &apache_analysis::fusion::mapping::ThermalMapping,
    depth: &apache_analysis::fusion::DepthImage,
    pose: &nalgebra::Matrix4<f64>,
) -> anyhow::Result<Vec<LeakCandidate>> {
    let labels = match &args.labels {
        Some(p) => {
            let img = image::open(p)
                .with_context(|| format!("reading the labels {}", p.display()))?
                .into_luma8();
            if img.dimensions() != (depth.width, depth.height) {
                anyhow::bail!(
                    "labels {} are {}x{}, the depth image {}x{}",
                    p.display(),
                    img.width(),
                    img.height(),
                    depth.width,
                    depth.height
                );
            }
            img.into_raw()
        }
        None => {
            labels_from_points(
                m.width,
                m.height,
                &m.point_d,
                pose,
                &SegmentLabelOptions::default(),
            )
            .context("labelling the depth image by segmentation")?
            .0
        }
    };
    let opts = LeakOptions {
        camera_pose_head: *pose,
        ..LeakOptions::default()
    };
    detect_leaks(&LeakInput::from_mapping(m, &labels), &opts).context("looking for cold spots")
}
