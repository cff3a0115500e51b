//! Malformed and out-of-range planner requests (generated from the message types) all get
//! Nacks, garbage frames never break the link, and none of it moves the PTU.

use std::time::Duration;

use crate::common::*;
use apache_daemon::KeepOut;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::frame;
use apache_protocol::planner::{
    ConfirmRequest, HeadState, InspectionRequest, LineParams, ReportPart, RequestBody,
    ResponseBody, RiskParams, Strategy as ScanStrategy, Window,
};
use apache_protocol::ptu::PanTilt;
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::TestRunner;

/// Angles outside the soft limits (±170 pan, ±60 tilt), millidegrees.
fn bad_pan() -> impl Strategy<Value = i32> {
    prop_oneof![i32::MIN..-170_001, 170_001..i32::MAX]
}
fn bad_tilt() -> impl Strategy<Value = i32> {
    prop_oneof![i32::MIN..-60_001, 60_001..i32::MAX]
}
fn any_pt() -> impl Strategy<Value = PanTilt> {
    (any::<i32>(), any::<i32>()).prop_map(|(p, t)| PanTilt::new(p, t))
}
fn bad_pt() -> impl Strategy<Value = PanTilt> {
    prop_oneof![
        (bad_pan(), any::<i32>()).prop_map(|(p, t)| PanTilt::new(p, t)),
        (any::<i32>(), bad_tilt()).prop_map(|(p, t)| PanTilt::new(p, t)),
        // Inside the keep-out box configured below.
        (-19_000..-11_000i32, 11_000..19_000i32).prop_map(|(p, t)| PanTilt::new(p, t)),
    ]
}
fn good_pt() -> impl Strategy<Value = PanTilt> {
    (-30_000..30_000i32, -20_000..10_000i32).prop_map(|(p, t)| PanTilt::new(p, t))
}

/// A window that is inverted, empty-but-nonzero or outside the limits.
fn bad_window() -> impl Strategy<Value = Window> {
    prop_oneof![
        (bad_pt(), any_pt()).prop_map(|(a, b)| Window { min: a, max: b }),
        (any_pt(), bad_pt()).prop_map(|(a, b)| Window { min: a, max: b }),
        good_pt().prop_map(|a| Window {
            min: PanTilt::new(a.pan + 1, a.tilt + 1),
            max: a
        }),
    ]
}

fn bad_line() -> impl Strategy<Value = LineParams> {
    prop_oneof![
        (45_001..u32::MAX, any::<u32>())
            .prop_map(|(spacing, velocity)| LineParams { spacing, velocity }),
        (1..9u32, 0..60_000u32).prop_map(|(spacing, velocity)| LineParams { spacing, velocity }),
        (100..10_000u32, 60_001..u32::MAX)
            .prop_map(|(spacing, velocity)| LineParams { spacing, velocity }),
    ]
}

fn good_window() -> Window {
    small_window()
}

/// Requests that must all be refused (the daemon is Idle, homed, with no jobs but job 1).
fn bad_request() -> impl Strategy<Value = RequestBody> {
    prop_oneof![
        (
            any::<u16>().prop_filter("not the version", |v| *v != 1),
            "[a-z]{0,8}"
        )
            .prop_map(|(version, c)| RequestBody::Hello {
                version,
                client: apache_protocol::planner::truncated(&c)
            }),
        (bad_pt(), any::<u32>()).prop_map(|(target, speed)| RequestBody::GoTo { target, speed }),
        (good_pt(), 60_001..u32::MAX)
            .prop_map(|(target, speed)| RequestBody::GoTo { target, speed }),
        (2..u32::MAX, bad_window(), bad_line(), any::<u32>()).prop_map(|(job_id, window, l, d)| {
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window,
                strategy: ScanStrategy::Raster(l),
                depth_resolution: d,
            })
        }),
        (2..u32::MAX, bad_line()).prop_map(|(job_id, l)| {
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window: good_window(),
                strategy: ScanStrategy::Raster(l),
                depth_resolution: 0,
            })
        }),
        (2..u32::MAX, prop_oneof![1..49u32, 10_001..u32::MAX]).prop_map(|(job_id, d)| {
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window: good_window(),
                strategy: ScanStrategy::RiskBased(RiskParams::default()),
                depth_resolution: d,
            })
        }),
        (2..u32::MAX, bad_line()).prop_map(|(job_id, l)| {
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window: good_window(),
                strategy: ScanStrategy::RiskBased(RiskParams {
                    high: Some(l),
                    ..Default::default()
                }),
                depth_resolution: 0,
            })
        }),
        // Job 1 exists already.
        Just(RequestBody::StartInspection(InspectionRequest {
            job_id: 1,
            window: good_window(),
            strategy: ScanStrategy::Raster(LineParams {
                spacing: 0,
                velocity: 0
            }),
            depth_resolution: 0,
        })),
        (2..u32::MAX, bad_pt(), any::<u32>()).prop_map(|(job_id, center, radius)| {
            RequestBody::StartConfirm(ConfirmRequest {
                job_id,
                center,
                radius,
            })
        }),
        (2..u32::MAX, good_pt(), 20_001..u32::MAX).prop_map(|(job_id, center, radius)| {
            RequestBody::StartConfirm(ConfirmRequest {
                job_id,
                center,
                radius,
            })
        }),
        (2..u32::MAX).prop_map(|job_id| RequestBody::Abort { job_id }),
        any::<u32>().prop_map(|job_id| RequestBody::Resume { job_id }),
        (2..u32::MAX, any::<u32>()).prop_map(|(job_id, offset)| RequestBody::GetReport {
            job_id,
            part: ReportPart::Json,
            offset
        }),
        any::<u32>().prop_map(|offset| RequestBody::GetReport {
            job_id: 1,
            part: ReportPart::RiskMap,
            offset
        }),
        (1_000_000..u32::MAX).prop_map(|offset| RequestBody::GetReport {
            job_id: 1,
            part: ReportPart::Json,
            offset
        }),
        Just(RequestBody::ClearEStop),
    ]
}

#[tokio::test(start_paused = true)]
async fn bad_requests_are_refused_and_never_move_the_ptu() {
    let (dir, h, runner, mut cfg) = rig("requests", WorldConfig::default());
    let control = h.control.clone();
    cfg.keep_out = vec![KeepOut {
        pan_deg: [-20.0, -10.0],
        tilt_deg: [10.0, 20.0],
    }];
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        // Job 1 (a short raster) gives the report requests something to refuse against.
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        c.drain_for(Duration::from_secs(1)).await;
        let pose = control.pose_deg();
        let mut runner = TestRunner::deterministic();
        let strat = bad_request();
        for _ in 0..300 {
            let body = strat.new_tree(&mut runner).unwrap().current();
            let r = c.request(body.clone()).await;
            assert!(matches!(r, ResponseBody::Nack { .. }), "{body:?} -> {r:?}");
        }
        // Garbage between frames, frames with a good CRC but a bad payload, and truncated
        // frames: the link survives and a malformed payload with a readable id gets a Nack.
        let mut raw = vec![0u8; 256];
        let n = frame::encode(0, &(4242u32, 200u8, [9u8; 7]), &mut raw).unwrap();
        c.send_raw(&raw[..n]).await;
        loop {
            match c.next().await.unwrap() {
                apache_protocol::planner::HeadToPlanner::Response(r) => {
                    assert_eq!(r.id, 4242);
                    assert!(matches!(r.body, ResponseBody::Nack { .. }));
                    break;
                }
                _ => continue,
            }
        }
        let mut rng_bytes = TestRunner::deterministic();
        for _ in 0..50 {
            let junk = proptest::collection::vec(any::<u8>(), 0..300)
                .new_tree(&mut rng_bytes)
                .unwrap()
                .current();
            c.send_raw(&junk).await;
        }
        c.send_raw(&[0]).await;
        assert_eq!(
            c.request(RequestBody::Ping { nonce: 9 }).await,
            ResponseBody::Pong { nonce: 9 }
        );
        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = control.pose_deg();
        assert!(
            (after.0 - pose.0).abs() < 0.01 && (after.1 - pose.1).abs() < 0.01,
            "{pose:?} -> {after:?}"
        );
        assert_eq!(d.state(), HeadState::Idle);
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn state_machine_refuses_out_of_state_requests() {
    let (dir, h, runner, cfg) = rig("states", WorldConfig::default());
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        // Not homed: GoTo is refused.
        let r = c
            .request(RequestBody::GoTo {
                target: PanTilt::new(1000, 0),
                speed: 0,
            })
            .await;
        assert!(
            matches!(
                r,
                ResponseBody::Nack {
                    code: apache_protocol::planner::NackCode::InvalidState,
                    ..
                }
            ),
            "{r:?}"
        );
        assert_eq!(c.request(RequestBody::Home).await, ResponseBody::Ok);
        let r = c.request(RequestBody::Home).await;
        assert!(
            matches!(r, ResponseBody::Nack { .. }),
            "homing twice: {r:?}"
        );
        // E-stop latches; motion and jobs are refused until it is cleared.
        assert_eq!(c.request(RequestBody::EStop).await, ResponseBody::Ok);
        assert_eq!(d.state(), HeadState::EStop);
        assert!(matches!(
            c.request(raster(5)).await,
            ResponseBody::Nack {
                code: apache_protocol::planner::NackCode::InvalidState,
                ..
            }
        ));
        assert!(matches!(
            c.request(RequestBody::Home).await,
            ResponseBody::Nack { .. }
        ));
        assert_eq!(c.request(RequestBody::ClearEStop).await, ResponseBody::Ok);
        assert_eq!(d.state(), HeadState::Idle);
        assert_eq!(
            c.request(raster(5)).await,
            ResponseBody::JobStarted { job_id: 5 }
        );
        let r = c.request(raster(6)).await;
        assert!(
            matches!(r, ResponseBody::Nack { .. }),
            "second job while busy: {r:?}"
        );
        // Stop pauses the job; Resume continues it.
        c.drain_for(Duration::from_secs(8)).await;
        assert_eq!(c.request(RequestBody::Stop).await, ResponseBody::Ok);
        c.drain_for(Duration::from_secs(1)).await;
        assert_eq!(d.state(), HeadState::Paused);
        assert_eq!(
            c.request(RequestBody::Resume { job_id: 5 }).await,
            ResponseBody::Ok
        );
        assert!(
            c.wait_job(
                5,
                apache_protocol::planner::JobState::Done,
                Duration::from_secs(300)
            )
            .await
        );
        assert!(matches!(
            c.request(RequestBody::Resume { job_id: 5 }).await,
            ResponseBody::Nack { .. }
        ));
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
