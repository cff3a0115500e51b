//! Costs of the simulator's hot paths: one ray cast, one RMLD footprint, one world
//! millisecond with every device streaming, and ten simulated seconds of the in-memory ports
//! under tokio's paused clock (the demo runs ~15 simulated minutes this way).

use std::hint::black_box;
use std::time::Duration;

use apache_hil_sim::ports::{self, InMemoryConfig};
use apache_hil_sim::rmld::{Rmld, RmldConfig};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{Port, World, WorldConfig};
use apache_protocol::lrf::LrfCommand;
use apache_protocol::rmld::RmldCommand;
use criterion::{criterion_main, Criterion};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn streaming_world() -> World {
    let mut w = World::new(Scene::paper_lab(), WorldConfig::default());
    w.host_write(
        Port::Lrf,
        LrfCommand::Continuous.format::<64>().unwrap().as_bytes(),
    );
    w.host_write(
        Port::Rmld,
        RmldCommand::Start.format::<64>().unwrap().as_bytes(),
    );
    w
}

fn benches(c: &mut Criterion) {
    let scene = Scene::paper_lab();
    let dir = scene.beam_dir(5.5, -2.5);
    c.bench_function("scene_cast_paper_lab", |b| {
        b.iter(|| scene.cast(black_box(scene.head.position), black_box(dir)))
    });
    let rmld = Rmld::new(RmldConfig::default(), 0);
    c.bench_function("rmld_footprint_19_rays", |b| {
        b.iter(|| rmld.footprint(black_box(5.5), black_box(-2.5), &scene))
    });
    let mut w = streaming_world();
    let mut sink = Vec::new();
    c.bench_function("world_step_1ms_streaming", |b| {
        b.iter(|| {
            w.step_n(1);
            for p in Port::ALL {
                w.host_read(p, &mut sink);
            }
            sink.clear();
        })
    });
    let mut g = c.benchmark_group("in_memory");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("ports_10s_simulated_paused", |b| {
        b.iter(|| {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .start_paused(true)
                .build()
                .unwrap();
            rt.block_on(async {
                let (mut sim, runner) =
                    ports::in_memory(streaming_world(), InMemoryConfig::default());
                let host = async {
                    sim.lrf
                        .write_all(LrfCommand::Continuous.format::<64>().unwrap().as_bytes())
                        .await
                        .unwrap();
                    let (mut b1, mut b2, mut b3) = ([0u8; 4096], [0u8; 4096], [0u8; 4096]);
                    let t0 = tokio::time::Instant::now();
                    let mut n = 0;
                    while t0.elapsed() < Duration::from_secs(10) {
                        tokio::select! {
                            r = sim.lrf.read(&mut b1) => n += r.unwrap(),
                            r = sim.rmld.read(&mut b2) => n += r.unwrap(),
                            r = sim.ptu.read(&mut b3) => n += r.unwrap(),
                        }
                    }
                    n
                };
                tokio::select! { _ = runner.run() => 0, n = host => n }
            })
        })
    });
    g.finish();
}

// The macro generates an undocumented `pub fn`.
#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(sim, super::benches);
}
criterion_main!(group::sim);
