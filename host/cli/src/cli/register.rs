//! `apache-head register`: thermal <-> visual registration by edge-based mutual information.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use apache_analysis::fusion::images::{load_gray, save_rgb_png};
use apache_analysis::fusion::register::{
    overlay_rgb, register, RegisterOptions, Similarity, TransformModel,
};

/// Transform family on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    /// Rotation, translation, uniform scale.
    Similarity,
    /// Full homography.
    Perspective,
}

/// Arguments of `apache-head register`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Visual image (any PNG/TIFF; colour is converted to luma).
    #[arg(long)]
    pub visual: PathBuf,
    /// Thermal image (16-bit Optris PNG, float TIFF or 8-bit grey).
    #[arg(long)]
    pub thermal: PathBuf,
    /// Transform family.
    #[arg(long, value_enum, default_value_t = Model::Similarity)]
    pub model: Model,
    /// Initial similarity `tx,ty,rot_deg,scale`: u_visual = scale·R(rot)·u_thermal + (tx, ty).
    #[arg(long, allow_hyphen_values = true, value_parser = parse_init)]
    pub init: Option<Similarity>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write overlay.png (thermal in red over the visual image) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_init(s: &str) -> Result<Similarity, String> {
    let [tx, ty, rot_deg, scale] = crate::args::finite_list::<4>(s, "tx,ty,rot_deg,scale")?;
    if scale <= 0.0 {
        return Err("the scale must be above zero".into());
    }
    Ok(Similarity {
        tx,
        ty,
        rot_deg,
        scale,
    })
}

/// Runs `apache-head register`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let init = args.init;
    let visual = load_gray(&args.visual).context("reading the visual image")?;
    let thermal = load_gray(&args.thermal).context("reading the thermal image")?;
    let opts = RegisterOptions {
        model: match args.model {
            Model::Similarity => TransformModel::Similarity,
            Model::Perspective => TransformModel::Perspective,
        },
        init,
        ..RegisterOptions::default()
    };
    let t0 = Instant::now();
    let r = register(&visual, &thermal, &opts).context("registering")?;
    let time_ms = t0.elapsed().as_secs_f64() * 1e3;
    let h = r.homography;
    let rows: Vec<[f64; 3]> = (0..3).map(|i| [h[(i, 0)], h[(i, 1)], h[(i, 2)]]).collect();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        save_rgb_png(
            &dir.join("overlay.png"),
            visual.width,
            visual.height,
            overlay_rgb(&visual, &thermal, &h),
        )?;
    }
    if args.json {
        let v = serde_json::json!({
            "homography": rows,
            "mi": r.mi,
            "iterations": r.iterations,
            "time_ms": time_ms,
        });
        println!("{v}");
    } else {
        let s = r.similarity;
        println!("homography (thermal px -> visual px):");
        for row in &rows {
            println!("  [{:12.6} {:12.6} {:12.4}]", row[0], row[1], row[2]);
        }
        println!(
            "similarity: tx {:.3} ty {:.3} rot {:.4} deg scale {:.5}",
            s.tx, s.ty, s.rot_deg, s.scale
        );
        println!(
            "objective {:.5}, {} iterations, {} evaluations, {:.1} ms",
            r.mi, r.iterations, r.evaluations, time_ms
        );
    }
    Ok(())
}
