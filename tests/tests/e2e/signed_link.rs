//! The signed planner link over real PTYs: with `planner_link.key_file` set, `apache-ctl`
//! without the key is refused and with `--key-file` works; a signed GoTo captured by the
//! test and written into the PTY again (before and after a daemon restart) does not move the
//! head, nor does an unsigned one written as `printf` would; the refusals show in `status`.

use std::time::{Duration, Instant};

use apache_protocol::frame::{self, FrameDecoder, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    HeadToPlanner, NackCode, Request, RequestBody, ResponseBody, DAEMON_LINK_ID,
};
use apache_protocol::ptu::PanTilt;
use apache_protocol::sign::{Key, Signer, Verifier};
use apache_tests::{ctl_json, scene, start_head, start_sim};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::scratch;

const KEY_HEX: &str = "0f1e2d3c4b5a69788796a5b4c3d2e1f00f1e2d3c4b5a69788796a5b4c3d2e1f0";

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

/// Writes `bytes` into the planner PTY and returns the body of the response to `id`,
/// checking that every frame the daemon sends is signed as the daemon.
async fn exchange(port: &str, bytes: &[u8], id: u32, daemon: &mut Verifier<1>) -> ResponseBody {
    let mut io = tokio_serial::SerialStream::open(&tokio_serial::new(port, 115_200))
        .expect("open the planner PTY");
    // A leading delimiter flushes whatever a previous writer left half-sent.
    io.write_all(&[0]).await.unwrap();
    io.write_all(bytes).await.unwrap();
    io.flush().await.unwrap();
    let mut dec: Box<FrameDecoder<MAX_PLANNER_FRAME>> = Box::new(FrameDecoder::new());
    let mut buf = [0u8; 512];
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let n = tokio::time::timeout_at(deadline, io.read(&mut buf))
            .await
            .expect("a response within 10 s")
            .unwrap();
        for &b in &buf[..n] {
            let Some(Ok(raw)) = dec.push(b) else { continue };
            raw.verify(daemon).expect("daemon frames are signed");
            if let Ok((_, HeadToPlanner::Response(r))) = frame::decode::<HeadToPlanner>(raw) {
                if r.id == id {
                    return r.body;
                }
            }
        }
    }
}

fn goto_frame(id: u32, pan_deg: f64, tilt_deg: f64, signer: Option<&mut Signer>) -> Vec<u8> {
    let req = Request {
        id,
        body: RequestBody::GoTo {
            target: PanTilt::new((pan_deg * 1e3) as i32, (tilt_deg * 1e3) as i32),
            speed: 0,
        },
    };
    let mut out = vec![0u8; MAX_PLANNER_FRAME];
    let n = match signer {
        Some(s) => frame::encode_signed(1, &req, s, &mut out).unwrap(),
        None => frame::encode(1, &req, &mut out).unwrap(),
    };
    out.truncate(n);
    out
}

fn is_unauthenticated(r: &ResponseBody) -> bool {
    matches!(
        r,
        ResponseBody::Nack {
            code: NackCode::Unauthenticated,
            ..
        }
    )
}

#[test]
fn signed_link_refuses_replayed_and_unsigned_frames_over_ptys() {
    let _one = crate::one_at_a_time();
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(signed_link());
}

async fn signed_link() {
    let dir = scratch("signed_link");
    let key_file = dir.join("planner.key");
    std::fs::write(&key_file, format!("{KEY_HEX}\n")).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let key_arg = key_file.to_string_lossy().into_owned();
    let set = format!("planner_link.key_file={key_arg}");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let data = dir.join("data");
    let mut head = start_head(&sim, &data, &["--set", &set], &dir).unwrap();
    let t = Duration::from_secs(20);
    let ctl = |port: &str, args: &[&str]| {
        let mut a = vec!["--key-file", key_arg.as_str()];
        a.extend_from_slice(args);
        ctl_json(port, &a, t, &dir).unwrap()
    };
    let status_until = |port: &str, what: &str, ok: &dyn Fn(&Value) -> bool| -> Value {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let (code, v) = ctl(port, &["status"]);
            assert_eq!(code, 0, "{v}");
            if ok(&v) {
                return v;
            }
            assert!(Instant::now() < deadline, "{what}: {v}");
            std::thread::sleep(Duration::from_millis(300));
        }
    };
    let near = |v: &Value, pan: f64, tilt: f64| {
        (v["pan_deg"].as_f64().unwrap() - pan).abs() < 0.2
            && (v["tilt_deg"].as_f64().unwrap() - tilt).abs() < 0.2
    };

    // Without the key, apache-ctl is refused.
    let (code, v) = ctl_json(&head.planner, &["status"], t, &dir).unwrap();
    assert_eq!(
        (code, v["nack"].as_str()),
        (3, Some("Unauthenticated")),
        "{v}"
    );

    // With it, it works.
    let (code, v) = ctl(&head.planner, &["home"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    status_until(&head.planner, "homed", &|v| {
        v["homed"] == true && v["state"] == "idle"
    });

    // A planner signing as link 2 (as apache-ctl would) points the head; the test keeps the
    // frame, as an attacker on the line would.
    let key = Key::from_hex(KEY_HEX).unwrap();
    let mut daemon = Verifier::new(key.clone(), 0).only_from(DAEMON_LINK_ID);
    let mut planner = Signer::new(key.clone(), 2, now_us());
    let captured = goto_frame(900, 10.0, 5.0, Some(&mut planner));
    let r = exchange(&head.planner, &captured, 900, &mut daemon).await;
    assert_eq!(r, ResponseBody::Ok);
    status_until(&head.planner, "at 10, 5", &|v| near(v, 10.0, 5.0));
    let (code, v) = ctl(&head.planner, &["goto", "0", "0"]);
    assert_eq!(code, 0, "{v}");
    status_until(&head.planner, "at 0, 0", &|v| near(v, 0.0, 0.0));

    // The captured frame, replayed three times, and an unsigned GoTo: refused, not executed.
    for _ in 0..3 {
        let r = exchange(&head.planner, &captured, 900, &mut daemon).await;
        assert!(is_unauthenticated(&r), "{r:?}");
    }
    let unsigned = goto_frame(901, -10.0, -5.0, None);
    let r = exchange(&head.planner, &unsigned, 901, &mut daemon).await;
    assert!(is_unauthenticated(&r), "{r:?}");
    std::thread::sleep(Duration::from_secs(2));
    let v = status_until(&head.planner, "still at 0, 0", &|_| true);
    assert!(near(&v, 0.0, 0.0), "a refused frame moved the head: {v}");
    let link = &v["link"];
    assert_eq!(link["signed"], true, "{v}");
    assert_eq!(link["replayed"], 3, "{v}");
    assert_eq!(link["unsigned"], 2, "{v}");

    // After a crash and restart (the counters were persisted within a second), the frame
    // captured a few seconds ago is still a replay, though it is newer than start - 60 s.
    std::thread::sleep(Duration::from_millis(1500));
    head.proc.kill9();
    let head = start_head(&sim, &data, &["--set", &set], &dir).unwrap();
    let mut daemon = Verifier::new(key, 0).only_from(DAEMON_LINK_ID);
    let r = exchange(&head.planner, &captured, 900, &mut daemon).await;
    assert!(is_unauthenticated(&r), "replay after a restart: {r:?}");
    let v = status_until(&head.planner, "after restart", &|_| true);
    assert_eq!(v["link"]["replayed"], 1, "{v}");
    assert!(near(&v, 0.0, 0.0), "{v}");
}
