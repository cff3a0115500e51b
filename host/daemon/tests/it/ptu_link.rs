//! The signed PTU link and the firmware's non-volatile E-stop latch, daemon and simulated
//! firmware together (in memory, paused clock): with the key provisioned on both ends the
//! head works, a foreign `SetLimits` or jog written onto the PTU line is refused and
//! counted by the firmware; forged telemetry written toward the daemon is refused and
//! counted by the daemon and changes nothing it sees; a PTU signing with another key is a
//! lost PTU; an E-stop survives a firmware reset and a daemon restart.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_hil_sim::world::{Port, WorldConfig};
use apache_protocol::frame::{encode, encode_signed, MAX_PTU_FRAME};
use apache_protocol::planner::{
    HeadFault, HeadState, LinkCounters, RequestBody, ResponseBody, Status,
};
use apache_protocol::ptu::{
    Limits, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags, PTU_FIRMWARE_LINK_ID,
    PTU_HOST_LINK_ID,
};
use apache_protocol::sign::{Key, Signer};

const KEY_HEX: &str = "3f2a9c0d11b7e4f5a6c8d9e0f1a2b3c4d5e6f708192a3b4c5d6e7f8091a2b3c4";

async fn status(c: &mut Client) -> Status {
    match c.request(RequestBody::GetStatus).await {
        ResponseBody::Status(s) => s,
        other => panic!("{other:?}"),
    }
}

async fn home(c: &mut Client) {
    assert_eq!(c.request(RequestBody::Home).await, ResponseBody::Ok);
    let t0 = tokio::time::Instant::now();
    while !status(c).await.homed {
        assert!(t0.elapsed() < Duration::from_secs(20), "homing");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A keyed world and a daemon configuration holding the same key.
fn keyed_rig(name: &str) -> (std::path::PathBuf, WorldConfig, apache_daemon::DaemonConfig) {
    let key = Key::from_hex(KEY_HEX).unwrap();
    let mut wc = WorldConfig::default();
    wc.ptu.provision_key(&key);
    let dir = data_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("ptu.key");
    std::fs::write(&key_file, KEY_HEX).unwrap();
    let mut cfg = config(&dir);
    cfg.ptu_link.key_file = Some(key_file);
    (dir, wc, cfg)
}

fn frame(cmd: &PtuCommand, signer: Option<&mut Signer>) -> Vec<u8> {
    let mut buf = [0u8; MAX_PTU_FRAME];
    let n = match signer {
        Some(s) => encode_signed(0x7777, cmd, s, &mut buf).unwrap(),
        None => encode(0x7777, cmd, &mut buf).unwrap(),
    };
    buf[..n].to_vec()
}

#[tokio::test(start_paused = true)]
async fn a_foreign_writer_on_a_signed_ptu_link_changes_nothing() {
    let (dir, wc, cfg) = keyed_rig("ptu-signed");
    let (h, runner) = sim(world(wc));
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        home(&mut c).await;
        let goto = RequestBody::GoTo {
            target: PanTilt::new(10_000, 5_000),
            speed: 0,
        };
        assert_eq!(c.request(goto).await, ResponseBody::Ok);
        tokio::time::sleep(Duration::from_secs(2)).await;
        let p = control.pose_deg();
        assert!(
            (p.0 - 10.0).abs() < 0.05 && (p.1 - 5.0).abs() < 0.05,
            "{p:?}"
        );
        let limits = control.with(|w| *w.ptu.controller().limits());
        // Unsigned, and signed with a wrong key: a foreign SetLimits and a jog.
        let foreign = PtuCommand::SetLimits(Limits {
            max_vel: 1_000_000,
            max_acc: 100_000_000,
            ..limits
        });
        let narrow = PtuCommand::SetLimits(Limits {
            max_vel: 1_000,
            ..limits
        });
        let jog = PtuCommand::Velocity {
            pan: 30_000,
            tilt: 0,
        };
        let mut forger = Signer::new(Key::new([9; 32]), PTU_HOST_LINK_ID, u64::MAX / 2);
        let mut bytes = frame(&foreign, None);
        bytes.extend(frame(&narrow, None));
        bytes.extend(frame(&jog, None));
        bytes.extend(frame(&narrow, Some(&mut forger)));
        bytes.extend(frame(&jog, Some(&mut forger)));
        control.with(|w| w.host_write(Port::Ptu, &bytes));
        tokio::time::sleep(Duration::from_secs(1)).await;
        let (now, refused) = control.with(|w| {
            let ctl = w.ptu.controller();
            (*ctl.limits(), ctl.stats().serial_unauthenticated)
        });
        assert_eq!(now, limits, "a foreign SetLimits took effect");
        assert_eq!(refused, 5);
        let q = control.pose_deg();
        assert!(
            (q.0 - p.0).abs() < 0.01 && (q.1 - p.1).abs() < 0.01,
            "moved: {q:?}"
        );
        // The daemon's own signed traffic goes on.
        assert_eq!(d.state(), HeadState::Idle);
        let back = RequestBody::GoTo {
            target: PanTilt::new(0, 0),
            speed: 0,
        };
        assert_eq!(c.request(back).await, ResponseBody::Ok);
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn an_unkeyed_daemon_cannot_move_a_keyed_ptu() {
    let (dir, wc, mut cfg) = keyed_rig("ptu-unkeyed");
    cfg.ptu_link.key_file = None;
    let (h, runner) = sim(world(wc));
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let r = c.request(RequestBody::Home).await;
        assert!(matches!(r, ResponseBody::Nack { .. }), "{r:?}");
        tokio::time::sleep(Duration::from_secs(2)).await;
        let (homed, refused, session) = control.with(|w| {
            let ctl = w.ptu.controller();
            (
                ctl.homed(),
                ctl.stats().serial_unauthenticated,
                ctl.session(),
            )
        });
        assert!(!homed);
        assert!(refused > 10, "{refused}");
        assert_eq!(session, None, "unsigned heartbeats opened a session");
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn estop_survives_a_firmware_reset_and_a_daemon_restart() {
    let (dir, wc, cfg) = keyed_rig("ptu-reset");
    let (h, runner) = sim(world(wc));
    let control = h.control.clone();
    let test = async {
        let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        home(&mut c).await;
        assert_eq!(c.request(RequestBody::EStop).await, ResponseBody::Ok);
        tokio::time::sleep(Duration::from_millis(200)).await;
        // The daemon dies, then the firmware resets (power cycle of the PTU board).
        drop(d);
        drop(c);
        tokio::time::sleep(Duration::from_millis(500)).await;
        control.with(|w| w.ptu.reset());
        assert!(control.with(|w| w.ptu.controller().estop_command_latched()));
        tokio::time::sleep(Duration::from_millis(500)).await;

        let (d, mut c) = start_with(&cfg, devices).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(d.state(), HeadState::EStop, "the stored latch is seen");
        let before = control.pose_deg();
        let r = c.request(RequestBody::Home).await;
        assert!(matches!(r, ResponseBody::Nack { .. }), "{r:?}");
        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = control.pose_deg();
        assert!(
            (after.0 - before.0).abs() < 0.01 && (after.1 - before.1).abs() < 0.01,
            "moved from {before:?} to {after:?}"
        );
        // The operator's (signed) clear releases it; the reset left the axes unhomed.
        assert_eq!(c.request(RequestBody::ClearEStop).await, ResponseBody::Ok);
        assert!(!control.with(|w| w.ptu.controller().estop_command_latched()));
        home(&mut c).await;
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

/// A frame as the PTU would send it, after a lone delimiter (it ends whatever partial frame
/// of the firmware's is on the line, as a device spliced into it would).
fn reply_frame(reply: &PtuReply, signer: Option<&mut Signer>) -> Vec<u8> {
    let mut buf = [0u8; MAX_PTU_FRAME];
    let n = match signer {
        Some(s) => encode_signed(0x0101, reply, s, &mut buf).unwrap(),
        None => encode(0x0101, reply, &mut buf).unwrap(),
    };
    let mut out = vec![0u8];
    out.extend_from_slice(&buf[..n]);
    out
}

async fn ptu_counters(c: &mut Client) -> LinkCounters {
    match c.request(RequestBody::GetPtuLinkStats).await {
        ResponseBody::PtuLinkStats(s) => s,
        other => panic!("{other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn forged_telemetry_on_a_signed_ptu_link_is_refused_and_counted() {
    let (dir, wc, cfg) = keyed_rig("ptu-forged-telemetry");
    let (h, runner) = sim(world(wc));
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        home(&mut c).await;
        let goto = RequestBody::GoTo {
            target: PanTilt::new(10_000, 5_000),
            speed: 0,
        };
        assert_eq!(c.request(goto).await, ResponseBody::Ok);
        tokio::time::sleep(Duration::from_secs(2)).await;
        let before = ptu_counters(&mut c).await;
        assert!(before.signed);
        assert!(before.accepted > 100, "{before:?}");
        assert_eq!(
            (
                before.unsigned,
                before.bad_tag,
                before.replayed,
                before.refused_other
            ),
            (0, 0, 0, 0),
            "the firmware's own frames are all accepted: {before:?}"
        );
        // Forged telemetry: the head far away and E-stopped, then "not E-stopped" at 0/0;
        // unsigned, signed with another key, signed with the right key as the host (a
        // reflected frame) and signed by the firmware with an old counter (a replay).
        let flags = StateFlags(StateFlags::HOMED | StateFlags::ESTOP);
        let far = PtuReply::State(PtuState {
            position: PanTilt::new(-120_000, 40_000),
            flags,
            ..PtuState::default()
        });
        let calm = PtuReply::State(PtuState {
            position: PanTilt::new(0, 0),
            flags: StateFlags(StateFlags::HOMED),
            ..PtuState::default()
        });
        let key = Key::from_hex(KEY_HEX).unwrap();
        let mut other_key = Signer::new(Key::new([9; 32]), PTU_FIRMWARE_LINK_ID, u64::MAX / 2);
        let mut as_host = Signer::new(key.clone(), PTU_HOST_LINK_ID, u64::MAX / 2);
        let mut replayer = Signer::new(key, PTU_FIRMWARE_LINK_ID, 0);
        let mut bytes = Vec::new();
        for r in [&far, &calm] {
            bytes.extend(reply_frame(r, None));
            bytes.extend(reply_frame(r, Some(&mut other_key)));
            bytes.extend(reply_frame(r, Some(&mut as_host)));
            bytes.extend(reply_frame(r, Some(&mut replayer)));
        }
        control.with(|w| w.device_write(Port::Ptu, &bytes));
        tokio::time::sleep(Duration::from_millis(500)).await;
        let after = ptu_counters(&mut c).await;
        assert_eq!(after.unsigned, 2, "{after:?}");
        assert_eq!(after.bad_tag, 2, "{after:?}");
        assert_eq!(after.refused_other, 2, "{after:?}");
        assert_eq!(after.replayed, 2, "{after:?}");
        assert!(after.accepted > before.accepted, "telemetry goes on");
        // The daemon's view never took the forged pose or E-stop.
        assert_eq!(d.state(), HeadState::Idle);
        let s = status(&mut c).await;
        assert!(
            (s.pose.pan - 10_000).abs() < 100 && (s.pose.tilt - 5_000).abs() < 100,
            "{:?}",
            s.pose
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn a_ptu_signing_with_another_key_is_a_lost_link() {
    let (dir, mut wc, cfg) = keyed_rig("ptu-other-key");
    wc.ptu.provision_key(&Key::new([7; 32]));
    let (h, runner) = sim(world(wc));
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        // Past the daemon's start-up grace, after which an absent PTU is a fault.
        tokio::time::sleep(Duration::from_secs(3)).await;
        let s = status(&mut c).await;
        assert!(
            s.faults & HeadFault::PtuLost.bit() != 0,
            "every frame from the PTU refused: the PTU counts as lost ({s:?})"
        );
        let n = ptu_counters(&mut c).await;
        assert_eq!(n.accepted, 0, "{n:?}");
        assert!(n.bad_tag > 10, "{n:?}");
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
