//! The PTU's E-stop latch lives in the firmware: E-stop, kill (drop) the daemon, restart it
//! on the same head: it starts in `EStop` and a `GoTo` is refused with no motion, until the
//! operator clears it.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{HeadState, RequestBody, ResponseBody, Status};
use apache_protocol::ptu::PanTilt;

async fn status(c: &mut Client) -> Status {
    match c.request(RequestBody::GetStatus).await {
        ResponseBody::Status(s) => s,
        other => panic!("{other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn estop_survives_a_daemon_restart() {
    let (dir, h, runner, cfg) = rig("estop-restart", WorldConfig::default());
    let control = h.control.clone();
    let test = async {
        let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(c.request(RequestBody::Home).await, ResponseBody::Ok);
        let t0 = tokio::time::Instant::now();
        while !(status(&mut c).await.homed && d.state() == HeadState::Idle) {
            assert!(t0.elapsed() < Duration::from_secs(20), "homing");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert_eq!(c.request(RequestBody::EStop).await, ResponseBody::Ok);
        tokio::time::sleep(Duration::from_millis(200)).await;
        // Killed: no shutdown, no goodbye to the PTU.
        drop(d);
        drop(c);
        tokio::time::sleep(Duration::from_secs(1)).await;

        let (d, mut c) = start_with(&cfg, devices).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(d.state(), HeadState::EStop, "the firmware's latch is seen");
        let before = control.pose_deg();
        let goto = RequestBody::GoTo {
            target: PanTilt::new(10_000, 5_000),
            speed: 0,
        };
        let r = c.request(goto.clone()).await;
        assert!(matches!(r, ResponseBody::Nack { .. }), "{r:?}");
        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = control.pose_deg();
        assert!(
            (after.0 - before.0).abs() < 0.01 && (after.1 - before.1).abs() < 0.01,
            "moved from {before:?} to {after:?}"
        );
        // The operator clears it: motion works again.
        assert_eq!(c.request(RequestBody::ClearEStop).await, ResponseBody::Ok);
        assert_eq!(d.state(), HeadState::Idle);
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(c.request(goto).await, ResponseBody::Ok);
        tokio::time::sleep(Duration::from_secs(3)).await;
        let p = control.pose_deg();
        assert!(
            (p.0 - 10.0).abs() < 0.05 && (p.1 - 5.0).abs() < 0.05,
            "{p:?}"
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
