//! A raster job and a risk job on the paper-lab scene, in simulated time, find the cell.

mod daemon_common;

use std::time::Duration;

use apache_hil_sim::world::WorldConfig;
use apache_host::daemon::Daemon;
use apache_host::devices::Devices;
use apache_protocol::planner::{Event, HeadState, JobState, ResponseBody};
use daemon_common::*;

#[tokio::test(start_paused = true)]
async fn raster_job_finds_the_cell() {
    let dir = data_dir("raster");
    let (h, runner) = sim(world(WorldConfig::default()));
    let cfg = config(&dir);
    let test = async {
        let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
        let d = Daemon::start(cfg.clone(), devices).await.unwrap();
        let mut c = Client::connect(&d);
        assert_eq!(c.request(raster(1)).await, ResponseBody::JobStarted { job_id: 1 });
        assert!(c.wait_job(1, JobState::Done, Duration::from_secs(300)).await, "job done");
        let r = report(&dir, 1);
        eprintln!("{r}");
        assert_eq!(r["strategy"], "raster");
        assert_eq!(r["state"], "done");
        assert!(r["samples"].as_u64().unwrap() > 50, "{r}");
        assert!(finds_cell(&r, 1.5), "{r}");
        let idx = c.gas_indices(1);
        assert_eq!(idx.len() as u64, r["samples"].as_u64().unwrap());
        assert!(idx.windows(2).all(|w| w[1] == w[0] + 1));
        assert!(c.events.iter().any(|e| matches!(e, Event::StateChanged { to: HeadState::GasScan, .. })));
        assert!(c.events.iter().any(|e| matches!(e, Event::LeakFound { job_id: 1, .. })));
        d.shutdown().await;
    };
    tokio::select! { _ = runner.run() => unreachable!(), _ = test => {} }
    let _ = std::fs::remove_dir_all(&dir);
}
