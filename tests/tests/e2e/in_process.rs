//! The planner client against the real daemon and the simulated head, all in this process
//! under tokio's paused clock (the demo's set-up, on a small scene): a raster job's events,
//! report and pictures agree with each other and with the simulator's ground truth.

use std::cell::Cell;
use std::time::Duration;

use apache_client::{pan_tilt, ClientError, PlannerClient};
use apache_daemon::devices::Devices;
use apache_daemon::{Daemon, DaemonConfig};
use apache_hil_sim::ports;
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::planner::{
    Event, InspectionRequest, JobState, LineParams, NackCode, ReportPart, Strategy, Window,
    PLANNER_LINK_VERSION,
};
use apache_protocol::units::mdeg_to_deg;
use apache_tests::{angles_to, has_leak_near, scene};

use crate::scratch;

const CELL: [f64; 3] = [4.1, 0.4, 0.815];
const HEAD: [f64; 3] = [0.0, 0.0, 1.0];

#[test]
fn client_runs_a_raster_job_against_the_simulated_head() {
    let _one = crate::one_at_a_time();
    let dir = scratch("in_process");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .unwrap();
    let scene = Scene::load(scene("small-lab.toml")).unwrap();
    let world = World::new(
        scene,
        WorldConfig {
            seed: 3,
            ..Default::default()
        },
    );
    let (sim, runner) = ports::in_memory(world, Default::default());
    let control = sim.control.clone();
    // Ground truth: the widest pose the PTU reached, sampled every simulated millisecond.
    let extent = Cell::new([f64::MAX, f64::MIN, f64::MAX, f64::MIN]);
    let done = Cell::new(false);
    let sampler = async {
        while !done.get() {
            let (p, t) = control.pose_deg();
            let [a, b, c, d] = extent.get();
            extent.set([a.min(p), b.max(p), c.min(t), d.max(t)]);
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    };
    let data_dir = dir.join("data");
    let body = async {
        let cfg = DaemonConfig {
            data_dir: data_dir.clone(),
            ..DaemonConfig::default()
        };
        let devices = Devices::from_streams(sim.ptu, sim.lrf, sim.rmld, &cfg);
        let daemon = Daemon::start(cfg, devices).await.expect("daemon starts");
        let (ours, theirs) = tokio::io::duplex(1 << 16);
        let _link = daemon.serve_planner(theirs);
        let client = PlannerClient::with_timeout(ours, Duration::from_secs(30));
        let (version, _, _) = client.hello("in-process test").await.unwrap();
        assert_eq!(version, PLANNER_LINK_VERSION);

        let mut events = client.subscribe();
        let req = InspectionRequest {
            job_id: 5,
            window: Window {
                min: pan_tilt(3.0, -5.0).unwrap(),
                max: pan_tilt(9.0, 0.0).unwrap(),
            },
            strategy: Strategy::Raster(LineParams {
                spacing: 1000,
                velocity: 10_000,
            }),
            depth_resolution: 0,
        };
        assert_eq!(client.inspect(req).await.unwrap(), 5);
        // Reusing a job id is refused, and the running job is not disturbed.
        match client.inspect(req).await {
            Err(ClientError::Nack { code, .. }) => {
                assert!(
                    matches!(code, NackCode::InvalidArgument | NackCode::Busy),
                    "{code:?}"
                )
            }
            other => panic!("a second StartInspection was not refused: {other:?}"),
        }
        let summary = tokio::time::timeout(
            Duration::from_secs(600),
            client.wait_job_done(5, Duration::from_secs(1)),
        )
        .await
        .expect("the job finishes within 10 simulated minutes")
        .unwrap();
        assert_eq!(summary.state, JobState::Done);

        // Events: gap-free reading indices, one per reading the daemon counts, and a leak.
        let mut indices = Vec::new();
        let mut leaks = 0;
        while let Ok(ev) = events.try_recv() {
            match ev {
                Event::GasReading {
                    job_id: 5,
                    index,
                    pose,
                    ..
                } => {
                    indices.push(index);
                    // Readings are taken on the sweeps, inside the window (small slack for
                    // the beam's pose interpolation at the line ends).
                    let (p, t) = (mdeg_to_deg(pose.pan), mdeg_to_deg(pose.tilt));
                    assert!(
                        (2.5..=9.5).contains(&p) && (-5.5..=0.5).contains(&t),
                        "reading {index} at {p:.2}, {t:.2} outside the window"
                    );
                }
                Event::LeakFound {
                    job_id: 5, pose, ..
                } => {
                    leaks += 1;
                    eprintln!(
                        "leak event at {:.2}, {:.2}",
                        mdeg_to_deg(pose.pan),
                        mdeg_to_deg(pose.tilt)
                    );
                }
                _ => {}
            }
        }
        let expect: Vec<u32> = (0..summary.readings).collect();
        assert_eq!(
            indices, expect,
            "reading events are not 0..{}",
            summary.readings
        );
        assert_eq!(leaks, 1, "one cell, one LeakFound event");

        // The report, fetched in chunks, matches the summary and names the cell.
        let bytes = client.fetch_report(5, ReportPart::Json).await.unwrap();
        let report: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(
            report["samples"].as_u64(),
            Some(u64::from(summary.readings))
        );
        assert_eq!(report["strategy"], "raster");
        let (pan, tilt) = angles_to(HEAD, CELL);
        assert!(
            has_leak_near(&report["leaks"], pan, tilt, 1.0),
            "{}",
            report["leaks"]
        );
        assert_eq!(
            report["leaks"].as_array().map(Vec::len),
            Some(1),
            "{}",
            report["leaks"]
        );
        // The gas image over the link is byte for byte the file the daemon wrote.
        let png = client.fetch_report(5, ReportPart::GasImage).await.unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
        let on_disk = std::fs::read(data_dir.join("jobs/5/gas.png")).unwrap();
        assert_eq!(png, on_disk);
        drop(client);
        daemon.shutdown().await;
        done.set(true);
    };
    rt.block_on(async {
        tokio::select! {
            // The simulation ends once the daemon closed its ports at shutdown.
            _ = runner.run() => assert!(done.get(), "the simulation stopped early"),
            _ = async { tokio::join!(body, sampler) } => {}
        }
    });
    // Ground truth: the mechanism never left the soft limits (pan ±170°, tilt ±60°), homing
    // included.
    let [p0, p1, t0, t1] = extent.get();
    eprintln!("PTU extent: pan {p0:.2}..{p1:.2}, tilt {t0:.2}..{t1:.2}");
    assert!(
        p0 >= -170.0 && p1 <= 170.0 && t0 >= -60.0 && t1 <= 60.0,
        "the PTU left its soft limits"
    );
}
