//! Fusion benchmarks: the 640x480 depth -> thermal mapping (bar: < 2 ms) and the EMI
//! registration, plus the 50-pair seeded accuracy evaluation of EMI against single-level
//! plain MI (bar: mean corner error < 1 thermal px in ≥ 95 % of pairs, median < 300 ms).
//!
//! `cargo bench -p apache-analysis --bench fusion` runs everything; `-- mapping` only the
//! criterion part; set `FUSION_EVAL_PAIRS=N` to change the number of evaluated pairs,
//! `FUSION_EVAL_FIRST=S` to start at seed S, `FUSION_EVAL_SKIP_PLAIN=1` to evaluate EMI
//! alone and `FUSION_EVAL_VERBOSE=1` for one line per pair.

use std::time::Instant;

use apache_analysis::fusion::camera::{CameraModel, Distortion};
use apache_analysis::fusion::images::{DepthImage, ImageF32};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions, ThermalMapping};
use apache_analysis::fusion::register::{corner_error, register, RegisterOptions};
use apache_analysis::fusion::synth::synth_pair;
use criterion::Criterion;
use nalgebra::Matrix4;

fn cameras() -> (CameraModel, CameraModel, Matrix4<f64>) {
    let d = CameraModel::new(
        640,
        480,
        570.3,
        570.3,
        319.5,
        239.5,
        Distortion {
            k1: 0.05,
            k2: -0.12,
            p1: 0.001,
            p2: -0.0005,
            k3: 0.02,
            ..Distortion::NONE
        },
    )
    .expect("valid depth camera");
    let t = CameraModel::new(
        382,
        288,
        380.0,
        380.0,
        190.5,
        143.5,
        Distortion {
            k1: -0.21,
            k2: 0.12,
            p1: 0.001,
            p2: -0.0005,
            k3: -0.02,
            ..Distortion::NONE
        },
    )
    .expect("valid thermal camera");
    let e = Matrix4::new(
        0.9998, -0.0175, 0.0, 0.045, 0.0175, 0.9998, 0.0, -0.01, 0.0, 0.0, 1.0, 0.002, 0.0, 0.0,
        0.0, 1.0,
    );
    (d, t, e)
}

fn bench_mapping(c: &mut Criterion) {
    let (dc, tc, e) = cameras();
    let map = DepthToThermal::new(&dc, &tc, &e, MappingOptions::default()).expect("mapping");
    // A slanted wall with a box in front: every pixel valid, some occluded.
    let depth = DepthImage::new(
        640,
        480,
        (0..640 * 480)
            .map(|i| {
                let (x, y) = (i % 640, i / 640);
                if (250..400).contains(&x) && (150..330).contains(&y) {
                    1500
                } else {
                    (3000 + x * 2) as u16
                }
            })
            .collect(),
    )
    .expect("depth");
    let thermal = ImageF32::new(
        382,
        288,
        (0..382 * 288)
            .map(|i| 20.0 + (i % 382) as f32 * 0.05)
            .collect(),
    )
    .expect("thermal");
    let mut out = ThermalMapping::default();
    // The default uses every core (up to 8); the single-thread figure shows the kernel
    // alone and what a machine busy with other work gets.
    c.bench_function("mapping/depth_to_thermal_640x480", |b| {
        b.iter(|| map.map_into(&depth, &thermal, &mut out).expect("map"))
    });
    let single = map.clone().with_threads(1);
    c.bench_function("mapping/depth_to_thermal_640x480_1thread", |b| {
        b.iter(|| single.map_into(&depth, &thermal, &mut out).expect("map"))
    });
    // The SSE2 build of the passes, i.e. what a CPU without AVX2 runs.
    let sse2 = map.clone().with_avx2(false);
    c.bench_function("mapping/depth_to_thermal_640x480_sse2", |b| {
        b.iter(|| sse2.map_into(&depth, &thermal, &mut out).expect("map"))
    });
    c.bench_function("mapping/ray_table_640x480", |b| {
        b.iter(|| dc.ray_table().expect("rays"))
    });
}

fn bench_register(c: &mut Criterion) {
    let pair = synth_pair(1);
    let mut g = c.benchmark_group("register");
    g.sample_size(10);
    g.bench_function("emi_similarity_640x480_382x288", |b| {
        b.iter(|| register(&pair.visual, &pair.thermal, &RegisterOptions::default()).expect("reg"))
    });
    let one = RegisterOptions {
        threads: 1,
        ..RegisterOptions::default()
    };
    g.bench_function("emi_similarity_640x480_382x288_1thread", |b| {
        b.iter(|| register(&pair.visual, &pair.thermal, &one).expect("reg"))
    });
    g.finish();
}

/// Runs `opts` on the seeded pairs and prints the figures.
fn evaluate(name: &str, first: u64, pairs: usize, opts: &RegisterOptions) {
    let mut errs = Vec::new();
    let mut times = Vec::new();
    for seed in first..first + pairs as u64 {
        let p = synth_pair(seed);
        let t0 = Instant::now();
        let r = register(&p.visual, &p.thermal, opts);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        let e = r.map_or(f64::INFINITY, |r| {
            corner_error(&r.homography, &p.truth.homography(), 382, 288)
        });
        if std::env::var_os("FUSION_EVAL_VERBOSE").is_some() {
            println!(
                "  {name} seed {seed}: corner error {e:.3} px, {:.1} ms, truth {:?}",
                times[times.len() - 1],
                p.truth
            );
        }
        errs.push(e);
    }
    let ok = errs.iter().filter(|e| **e < 1.0).count();
    let mut sorted = errs.clone();
    sorted.sort_by(f64::total_cmp);
    times.sort_by(f64::total_cmp);
    println!(
        "{name}: {ok}/{pairs} pairs ({:.0} %) with mean corner error < 1 thermal px; corner error median {:.3} px, 95th pct {:.3} px; time median {:.1} ms, max {:.1} ms",
        100.0 * ok as f64 / pairs as f64,
        sorted[pairs / 2],
        sorted[(pairs * 95 / 100).min(pairs - 1)],
        times[pairs / 2],
        times[pairs - 1]
    );
}

fn main() {
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let wants = |s: &str| filter.is_empty() || filter.iter().any(|f| s.contains(f.as_str()));
    if wants("mapping") || wants("register") {
        let mut c = Criterion::default().configure_from_args();
        bench_mapping(&mut c);
        bench_register(&mut c);
        c.final_summary();
    }
    if wants("eval") {
        let pairs: usize = std::env::var("FUSION_EVAL_PAIRS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(50);
        let first: u64 = std::env::var("FUSION_EVAL_FIRST")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        evaluate(
            "EMI (pyramid, multi-start)",
            first,
            pairs,
            &RegisterOptions::default(),
        );
        if std::env::var_os("FUSION_EVAL_SKIP_PLAIN").is_none() {
            evaluate(
                "plain MI (single level, no edges)",
                first,
                pairs,
                &RegisterOptions::plain_mi(),
            );
        }
    }
}
