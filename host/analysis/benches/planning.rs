//! Segmentation + planning time on paper-lab-like synthetic scans of ~10k and ~100k points,
//! with the default threads (normal estimation on every core, up to 4) and on one thread.
//! Run: `cargo bench -p apache-analysis --bench planning`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use apache_analysis::planning::synthetic::{paper_lab, scan};
use apache_analysis::planning::{
    cloud_from_grid, plan_risk, segment_cloud, PlannerConfig, PtuLimits, Window,
};
use criterion::{criterion_group, criterion_main, Criterion};

fn bench(c: &mut Criterion) {
    let cfg = PlannerConfig::default();
    let limits = PtuLimits::default();
    let mut group = c.benchmark_group("planning");
    group.sample_size(20);
    // Steps chosen so the in-range cloud has about 10k and 100k points.
    for (label, step) in [("10k", 0.49), ("100k", 0.155)] {
        let w = Window {
            pan_deg: [-25.0, 25.0],
            tilt_deg: [-25.0, 25.0],
        };
        let g = scan(&paper_lab(), &w, step, 0.003, 1);
        let n = cloud_from_grid(&g, &cfg).points.len();
        eprintln!("{label}: {n} in-range points, grid {}x{}", g.cols, g.rows);
        group.bench_function(format!("segment_and_plan_{label}"), |b| {
            b.iter(|| plan_risk(&g, &cfg, &limits).expect("plan"))
        });
        let one = PlannerConfig {
            threads: 1,
            ..cfg.clone()
        };
        group.bench_function(format!("segment_and_plan_{label}_1thread"), |b| {
            b.iter(|| plan_risk(&g, &one, &limits).expect("plan"))
        });
        let cloud = cloud_from_grid(&g, &cfg);
        group.bench_function(format!("segment_only_{label}"), |b| {
            b.iter(|| segment_cloud(&cloud, &g, &cfg))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
