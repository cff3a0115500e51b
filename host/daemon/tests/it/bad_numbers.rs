//! Bad numbers that arrive as wire integers: out-of-range GoTo targets and speeds in a raw
//! frame, spacings below `min_spacing_deg`, and jobs whose estimated time is above
//! `max_job_s` are all refused with a Nack, and the head does not move.

use std::time::Duration;

use crate::common::*;
use apache_daemon::DaemonConfig;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::frame;
use apache_protocol::planner::{
    HeadState, HeadToPlanner, InspectionRequest, LineParams, NackCode, Request, RequestBody,
    ResponseBody, RiskParams, Strategy, Window,
};
use apache_protocol::ptu::PanTilt;

/// The full soft-limit window, ±170° × ±60°.
fn full_window() -> Window {
    Window {
        min: PanTilt::new(-170_000, -60_000),
        max: PanTilt::new(170_000, 60_000),
    }
}

fn nack_detail(r: &ResponseBody, want: NackCode) -> String {
    match r {
        ResponseBody::Nack { code, detail } if *code == want => detail.to_string(),
        other => panic!("expected a {want:?} Nack, got {other:?}"),
    }
}

/// Sends `payload` (postcard bytes of a `Request`, written by hand) in a frame and returns
/// the response to `id`.
async fn raw_request(c: &mut Client, id: u32, payload: &[u8; 17]) -> ResponseBody {
    let mut out = vec![0u8; 256];
    // A fixed-size byte array serialises as its bytes, so the payload goes out verbatim.
    let n = frame::encode(0, payload, &mut out).unwrap();
    c.send_raw(&out[..n]).await;
    loop {
        if let HeadToPlanner::Response(r) = c.next().await.expect("link closed") {
            if r.id == id {
                return r.body;
            }
        }
    }
}

#[tokio::test(start_paused = true)]
async fn goto_with_out_of_range_integers_in_a_raw_frame_is_refused() {
    let (dir, h, runner, cfg) = rig("bad-goto", WorldConfig::default());
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        // Homed and idle, so the only reason left to refuse is the numbers.
        assert_eq!(c.request(RequestBody::Home).await, ResponseBody::Ok);
        for _ in 0..600 {
            if d.state() == HeadState::Idle {
                break;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        assert_eq!(d.state(), HeadState::Idle);
        c.drain_for(Duration::from_secs(1)).await;
        let pose = control.pose_deg();

        // id 77, RequestBody::GoTo (variant 4), pan i32::MIN, tilt i32::MAX (zigzag
        // varints), speed u32::MAX (varint).
        let goto_extremes: [u8; 17] = [
            77, 4, 0xff, 0xff, 0xff, 0xff, 0x0f, 0xfe, 0xff, 0xff, 0xff, 0x0f, 0xff, 0xff, 0xff,
            0xff, 0x0f,
        ];
        // The bytes are what postcard makes of that request: the test speaks the real wire.
        let typed = Request {
            id: 77,
            body: RequestBody::GoTo {
                target: PanTilt::new(i32::MIN, i32::MAX),
                speed: u32::MAX,
            },
        };
        let mut enc = [0u8; 64];
        assert_eq!(
            postcard::to_slice(&typed, &mut enc).unwrap(),
            &goto_extremes[..]
        );
        let r = raw_request(&mut c, 77, &goto_extremes).await;
        let detail = nack_detail(&r, NackCode::OutOfLimits);
        assert!(detail.contains("soft limits"), "{detail}");

        // A target inside the limits with a speed above the PTU's limit.
        let r = c
            .request(RequestBody::GoTo {
                target: PanTilt::new(5_000, 0),
                speed: u32::MAX,
            })
            .await;
        nack_detail(&r, NackCode::OutOfLimits);
        // One millidegree past the pan limit.
        let r = c
            .request(RequestBody::GoTo {
                target: PanTilt::new(170_001, 0),
                speed: 0,
            })
            .await;
        nack_detail(&r, NackCode::OutOfLimits);

        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = control.pose_deg();
        assert!(
            (after.0 - pose.0).abs() < 0.01 && (after.1 - pose.1).abs() < 0.01,
            "the head moved: {pose:?} -> {after:?}"
        );
        assert_eq!(d.state(), HeadState::Idle);
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn fine_spacings_and_long_jobs_are_refused() {
    let (dir, h, runner, mut cfg) = rig("bad-jobs", WorldConfig::default());
    // A cap low enough that a full-window depth scan at 1° (≈ 13 min) exceeds it.
    cfg.max_job_s = 600.0;
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let pose = control.pose_deg();
        let inspect = |window, strategy, depth_resolution| {
            RequestBody::StartInspection(InspectionRequest {
                job_id: 7,
                window,
                strategy,
                depth_resolution,
            })
        };
        // 0.01° spacing: below min_spacing_deg (0.05°).
        let r = c
            .request(inspect(
                small_window(),
                Strategy::Raster(LineParams {
                    spacing: 10,
                    velocity: 10_000,
                }),
                0,
            ))
            .await;
        let detail = nack_detail(&r, NackCode::InvalidArgument);
        assert!(detail.contains("min_spacing_deg"), "{detail}");
        let r = c
            .request(inspect(
                small_window(),
                Strategy::RiskBased(RiskParams {
                    high: Some(LineParams {
                        spacing: 49,
                        velocity: 10_000,
                    }),
                    ..Default::default()
                }),
                0,
            ))
            .await;
        nack_detail(&r, NackCode::InvalidArgument);
        // ±170° × ±60° at 0.01 °/s: days of raster, refused on its estimate.
        let r = c
            .request(inspect(
                full_window(),
                Strategy::Raster(LineParams {
                    spacing: 1_000,
                    velocity: 10,
                }),
                0,
            ))
            .await;
        let detail = nack_detail(&r, NackCode::InvalidArgument);
        assert!(detail.contains("max_job_s"), "{detail}");
        // A risk job whose depth scan alone is above the cap.
        let r = c
            .request(inspect(
                full_window(),
                Strategy::RiskBased(RiskParams::default()),
                1_000,
            ))
            .await;
        let detail = nack_detail(&r, NackCode::InvalidArgument);
        assert!(
            detail.contains("depth scan") && detail.contains("max_job_s"),
            "{detail}"
        );
        tokio::time::sleep(Duration::from_secs(1)).await;
        let after = control.pose_deg();
        assert!(
            (after.0 - pose.0).abs() < 0.01 && (after.1 - pose.1).abs() < 0.01,
            "the head moved: {pose:?} -> {after:?}"
        );
        assert_eq!(d.state(), HeadState::Idle);
        // The checks do not refuse everything: a small raster still starts.
        let r = c.request(raster(8)).await;
        assert_eq!(r, ResponseBody::JobStarted { job_id: 8 });
        assert_eq!(
            c.request(RequestBody::Abort { job_id: 8 }).await,
            ResponseBody::Ok
        );
        c.drain_for(Duration::from_secs(1)).await;
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[test]
fn job_limits_are_configuration_keys() {
    let c = DaemonConfig::default();
    assert_eq!(c.min_spacing_deg, 0.05);
    assert_eq!(c.max_job_s, 4.0 * 3600.0);
    let c = DaemonConfig::from_toml_str("max_job_s = 600.0\nmin_spacing_deg = 0.1\n", "h.toml")
        .unwrap();
    assert_eq!((c.max_job_s, c.min_spacing_deg), (600.0, 0.1));
    for bad in [
        "max_job_s = 0.0",
        "max_job_s = -1.0",
        "max_job_s = nan",
        "min_spacing_deg = 0.0",
        "min_spacing_deg = inf",
        "[limits]\npan_deg = [-1e10, 170.0]",
        "[limits]\nmax_vel_deg_s = 1e10",
    ] {
        assert!(DaemonConfig::from_toml_str(bad, "h.toml").is_err(), "{bad}");
    }
}
