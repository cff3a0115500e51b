//! The signed planner link: with a key configured, unsigned, forged, replayed and damaged
//! frames never move the head, are answered with a Nack and counted; the daemon signs its
//! own frames.

use std::time::Duration;

use apache_hil_sim::world::WorldConfig;
use apache_protocol::frame::{self, FrameDecoder, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    HeadState, HeadToPlanner, LinkCounters, NackCode, Request, RequestBody, Response, ResponseBody,
    DAEMON_LINK_ID,
};
use apache_protocol::ptu::PanTilt;
use apache_protocol::sign::{Key, Signer, Verifier};
use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};

use crate::common::{drive, rig};

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

/// A planner speaking raw frames, checking that every daemon frame is signed.
struct Planner {
    io: DuplexStream,
    dec: Box<FrameDecoder<MAX_PLANNER_FRAME>>,
    daemon: Verifier<1>,
    next_id: u32,
}

impl Planner {
    fn frame(&mut self, body: RequestBody, signer: Option<&mut Signer>) -> (u32, Vec<u8>) {
        let id = self.next_id;
        self.next_id += 1;
        let mut out = vec![0u8; MAX_PLANNER_FRAME];
        let req = Request { id, body };
        let n = match signer {
            Some(s) => frame::encode_signed(7, &req, s, &mut out).unwrap(),
            None => frame::encode(7, &req, &mut out).unwrap(),
        };
        out.truncate(n);
        (id, out)
    }

    /// Writes `bytes` and returns the response to `id`.
    async fn send(&mut self, id: u32, bytes: &[u8]) -> ResponseBody {
        self.io.write_all(bytes).await.unwrap();
        loop {
            if let HeadToPlanner::Response(Response { id: rid, body }) = self.next().await {
                assert_eq!(rid, id);
                return body;
            }
        }
    }

    async fn next(&mut self) -> HeadToPlanner {
        let mut b = [0u8; 1];
        loop {
            assert_eq!(self.io.read(&mut b).await.unwrap(), 1, "link closed");
            if let Some(r) = self.dec.push(b[0]) {
                let raw = r.expect("daemon frames are intact");
                raw.verify(&mut self.daemon)
                    .expect("every daemon frame is signed as the daemon");
                return frame::decode(raw).unwrap().1;
            }
        }
    }

    /// Reads (and verifies) whatever comes for `t` of simulated time.
    async fn settle(&mut self, t: Duration) {
        let _ = tokio::time::timeout(t, async {
            loop {
                self.next().await;
            }
        })
        .await;
    }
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

#[tokio::test(start_paused = true)]
async fn unsigned_forged_replayed_and_damaged_frames_never_move_the_head() {
    let (dir, h, runner, mut cfg) = rig("link-auth", WorldConfig::default());
    let control = h.control.clone();
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("planner.key");
    std::fs::write(&key_file, format!("{}\n", "a5".repeat(32))).unwrap();
    cfg.planner_link.key_file = Some(key_file);
    let key = Key::new([0xa5; 32]);
    let test = async {
        let (d, _unsigned_client) = crate::common::start(h, &cfg).await;
        let (a, b) = tokio::io::duplex(1 << 20);
        d.serve_planner(b);
        let mut p = Planner {
            io: a,
            dec: Box::new(FrameDecoder::new()),
            daemon: Verifier::new(key.clone(), 0).only_from(DAEMON_LINK_ID),
            next_id: 1,
        };
        let mut signer = Signer::new(key.clone(), 1, now_us());
        let (id, f) = p.frame(RequestBody::Home, Some(&mut signer));
        assert_eq!(p.send(id, &f).await, ResponseBody::Ok);
        p.settle(Duration::from_secs(15)).await;
        assert_eq!(d.state(), HeadState::Idle);
        let goto = |pan, tilt| RequestBody::GoTo {
            target: PanTilt::new(pan, tilt),
            speed: 0,
        };
        let pose = || control.pose_deg();
        let home = pose();

        // Unsigned: refused, not executed.
        let (id, f) = p.frame(goto(10_000, 5_000), None);
        assert!(is_unauthenticated(&p.send(id, &f).await));
        // Signed with another key: a forged tag.
        let mut forger = Signer::new(Key::new([0x5a; 32]), 1, now_us());
        let (id, f) = p.frame(goto(10_000, 5_000), Some(&mut forger));
        assert!(is_unauthenticated(&p.send(id, &f).await));
        p.settle(Duration::from_secs(3)).await;
        assert_eq!(pose(), home, "refused frames never move the head");

        // A good signed GoTo moves it; captured, it is replayed after a second move.
        let (id, captured) = p.frame(goto(10_000, 5_000), Some(&mut signer));
        assert_eq!(p.send(id, &captured).await, ResponseBody::Ok);
        p.settle(Duration::from_secs(5)).await;
        let (pan, tilt) = pose();
        assert!(
            (pan - 10.0).abs() < 0.1 && (tilt - 5.0).abs() < 0.1,
            "{pan} {tilt}"
        );
        let (id, f) = p.frame(goto(0, 0), Some(&mut signer));
        assert_eq!(p.send(id, &f).await, ResponseBody::Ok);
        p.settle(Duration::from_secs(5)).await;
        let back = pose();
        for _ in 0..3 {
            assert!(is_unauthenticated(&p.send(id - 1, &captured).await));
        }
        p.settle(Duration::from_secs(3)).await;
        assert_eq!(pose(), back, "a replayed GoTo never moves the head");

        // A signed frame with a damaged CRC: answered `Corrupted` (its header survives).
        let (id, mut f) = p.frame(goto(10_000, 5_000), Some(&mut signer));
        let at = f.len() - 2;
        f[at] = if f[at] == 1 { 2 } else { 1 };
        let r = p.send(id, &f).await;
        assert!(
            matches!(
                r,
                ResponseBody::Nack {
                    code: NackCode::Corrupted,
                    ..
                }
            ),
            "{r:?}"
        );
        p.settle(Duration::from_secs(3)).await;
        assert_eq!(pose(), back);

        let (id, f) = p.frame(RequestBody::GetLinkStats, Some(&mut signer));
        let ResponseBody::LinkStats(c) = p.send(id, &f).await else {
            panic!("link stats")
        };
        assert_eq!(
            c,
            LinkCounters {
                signed: true,
                accepted: 4,
                unsigned: 1,
                bad_tag: 1,
                replayed: 3,
                refused_other: 0,
                bad_crc: 1,
                bad_frames: 0,
            }
        );
        d.shutdown().await;
        // Shutdown persisted the planner's last counter.
        let text = std::fs::read_to_string(dir.join("planner-link.counter")).unwrap();
        assert!(text.starts_with("1 "), "{text}");
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn a_daemon_without_a_key_reports_an_unauthenticated_link() {
    let (dir, h, runner, cfg) = rig("link-nokey", WorldConfig::default());
    let test = async {
        let (d, mut c) = crate::common::start(h, &cfg).await;
        let r = c.request(RequestBody::GetLinkStats).await;
        assert_eq!(r, ResponseBody::LinkStats(LinkCounters::default()));
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
