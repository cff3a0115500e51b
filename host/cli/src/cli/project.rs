//! `apache-head project`: maps a depth image onto a thermal image and,
//! with `--candidates`, looks for cold spots on pipes ("leak suspected"): the
//! pipe pixels come from `--labels` or, without it, from the planning segmentation of the
//! depth image (docs/thermal.md).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use apache_analysis::fusion::calib::{load_camera, load_extrinsics, load_rigid};
use apache_analysis::fusion::images::{load_depth_png, load_thermal, save_f32_tiff, save_rgb_png};
use apache_analysis::fusion::labels::{labels_from_points, SegmentLabelOptions};
use apache_analysis::fusion::leak::{detect_leaks, LeakInput, LeakOptions};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use apache_analysis::fusion::LeakCandidate;
use apache_client::{Candidate, CandidatesFile};

/// Arguments of `apache-head project`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Depth image: 16-bit PNG, z-depth in mm, 0 = invalid.
    #[arg(long)]
    pub depth: PathBuf,
    /// Depth camera intrinsics (ROS camera_info or OpenCV FileStorage YAML).
    #[arg(long)]
    pub depth_camera: PathBuf,
    /// Thermal camera intrinsics (ROS camera_info or OpenCV FileStorage YAML).
    #[arg(long)]
    pub thermal_camera: PathBuf,
    /// Extrinsics YAML with `T_thermal_depth` (p_T = T · p_D).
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
    let depth = load_depth_png(&args.depth).context("reading the depth image")?;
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
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        m.write_ply(&dir.join("cloud.ply"))?;
        save_rgb_png(
            &dir.join("overlay.png"),
            depth.width,
            depth.height,
            m.overlay_rgb(&depth),
        )?;
        save_f32_tiff(&dir.join("temperature.tiff"), &m.temperature_image())?;
    }
    println!(
        "{} valid depth pixels, {} with a temperature",
        m.valid_count(),
        m.mapped_count()
    );
    if let Some(path) = &args.candidates {
        let pose = match &args.camera_pose {
            Some(p) => load_rigid(p, "T_head_depth").context("reading the camera pose")?,
            None => LeakOptions::default().camera_pose_head,
        };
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
                    &pose,
                    &SegmentLabelOptions::default(),
                )
                .context("labelling the depth image by segmentation")?
                .0
            }
        };
        let opts = LeakOptions {
            camera_pose_head: pose,
            ..LeakOptions::default()
        };
        let cands = detect_leaks(&LeakInput::from_mapping(&m, &labels), &opts)
            .context("looking for cold spots")?;
        let text = serde_json::to_string_pretty(&candidates_file(&cands))? + "\n";
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!(
            "{} leak candidate(s) written to {}",
            cands.len(),
            path.display()
        );
        for c in &cands {
            println!(
                "  pan {:8.3}°  tilt {:8.3}°  ΔT {:5.2} K  {} px",
                c.pan_deg, c.tilt_deg, c.delta_k, c.area_px
            );
        }
    }
    Ok(())
}
