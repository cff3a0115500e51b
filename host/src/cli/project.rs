//! `apache-head project`: maps a depth image onto a thermal image (issue 7, part 2).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use apache_host::fusion::calib::{load_camera, load_extrinsics};
use apache_host::fusion::images::{load_depth_png, load_thermal, save_f32_tiff, save_rgb_png};
use apache_host::fusion::mapping::{DepthToThermal, MappingOptions};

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
    Ok(())
}
