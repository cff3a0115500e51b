//! The simulator's ports: in-memory streams under tokio's paused clock, real pseudo-terminals
//! opened with tokio-serial, and the virtual CAN bus; each device answers its protocol.

use std::time::Duration;

use apache_hil_sim::ports::{self, InMemoryConfig, PtyConfig};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::can::{encode_command, CanMessage, Reassembler};
use apache_protocol::frame::{encode, Decoder, MAX_PTU_FRAME};
use apache_protocol::lrf::{LrfCommand, LrfReading};
use apache_protocol::ptu::{PtuCommand, PtuReply};
use apache_protocol::rmld::{RmldCommand, RmldReading};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::timeout;

fn world(seed: u64) -> World {
    World::new(
        Scene::paper_lab(),
        WorldConfig {
            seed,
            ..WorldConfig::default()
        },
    )
}

/// Reads until a complete `\n`-terminated line starting with `prefix` arrives.
async fn read_line<S: AsyncRead + Unpin>(s: &mut S, prefix: &[u8]) -> Vec<u8> {
    let mut acc = Vec::new();
    let mut buf = [0u8; 256];
    loop {
        let n = s.read(&mut buf).await.expect("read");
        assert!(n > 0, "stream closed");
        acc.extend_from_slice(&buf[..n]);
        while let Some(end) = acc.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = acc.drain(..=end).collect();
            if line.starts_with(prefix) {
                return line;
            }
        }
    }
}

/// Sends GetState on the PTU link and waits for a State reply.
async fn ptu_state<S: AsyncRead + AsyncWrite + Unpin>(s: &mut S) -> apache_protocol::ptu::PtuState {
    let mut frame = [0u8; MAX_PTU_FRAME];
    let n = encode(1, &PtuCommand::GetState, &mut frame).expect("encode");
    s.write_all(&frame[..n]).await.expect("write");
    let mut dec: Decoder<PtuReply, MAX_PTU_FRAME> = Decoder::new();
    let mut buf = [0u8; 256];
    loop {
        let n = s.read(&mut buf).await.expect("read");
        assert!(n > 0, "stream closed");
        for &b in &buf[..n] {
            if let Some(Ok((_, PtuReply::State(st)))) = dec.push(b) {
                return st;
            }
        }
    }
}

/// The noise-free range at the PTU's power-up pose (it does not move unless commanded).
fn expected_range(pose: (f64, f64)) -> f64 {
    Scene::paper_lab()
        .probe(pose.0, pose.1, 30.0)
        .hit
        .expect("a surface at the power-up pose")
        .range_m
}

async fn talk_to_every_device<S: AsyncRead + AsyncWrite + Unpin>(
    ptu: &mut S,
    lrf: &mut S,
    rmld: &mut S,
    want_m: f64,
) {
    lrf.write_all(LrfCommand::Single.format::<64>().unwrap().as_bytes())
        .await
        .unwrap();
    let line = read_line(lrf, b"$LRF,").await;
    let r = LrfReading::parse(&line).expect("valid LRF line");
    let range = r.valid_range_m().expect("range");
    assert!((range - want_m).abs() < 0.03, "{range} vs {want_m}");

    rmld.write_all(RmldCommand::Read.format::<64>().unwrap().as_bytes())
        .await
        .unwrap();
    let line = read_line(rmld, b"$RMLD,").await;
    let r = RmldReading::parse(&line).expect("valid RMLD line");
    assert!(r.status.is_valid(), "{r:?}");
    let v = r.values_ppm_m().next().unwrap();
    assert!(v > 0.0 && v < 30.0, "ambient only: {v}");

    let st = ptu_state(ptu).await;
    assert!(st.time_us > 0, "{st:?}");
}

#[tokio::test(start_paused = true)]
async fn in_memory_devices_answer_under_paused_time() {
    let (mut sim, runner) = ports::in_memory(world(1), InMemoryConfig::default());
    let control = sim.control.clone();
    let want = expected_range(control.pose_deg());
    let host = async {
        timeout(
            Duration::from_secs(5),
            talk_to_every_device(&mut sim.ptu, &mut sim.lrf, &mut sim.rmld, want),
        )
        .await
        .expect("every device answers within 5 s of simulated time");
    };
    tokio::select! {
        _ = runner.run() => panic!("runner ended early"),
        _ = host => {}
    }
    let t = control.time_s();
    assert!(
        t > 0.0 && t < 1.0,
        "simulated time advanced with tokio's clock: {t}"
    );
}

#[tokio::test(start_paused = true)]
async fn spawn_in_memory_and_can_bus() {
    {
        let mut sim = ports::spawn_in_memory(world(2), InMemoryConfig::default());
        let frames = encode_command(1, 9, &PtuCommand::GetState).unwrap();
        for f in frames {
            sim.can.tx.send(f).await.unwrap();
        }
        let mut rx: Reassembler<4> = Reassembler::new();
        let got = timeout(Duration::from_secs(1), async {
            loop {
                let f = sim.can.rx.recv().await.expect("bus open");
                if let Ok(Some(CanMessage::Reply {
                    reply: PtuReply::State(st),
                    ..
                })) = rx.push(&f)
                {
                    return st;
                }
            }
        })
        .await
        .expect("a State reply over CAN");
        assert!(
            !got.flags.has(apache_protocol::ptu::StateFlags::FAULT),
            "{got:?}"
        );
        // Ground truth through the control handle.
        sim.control.with(|w| assert!(w.time_s() < 1.0));
    }
}

#[tokio::test]
async fn ptys_open_with_tokio_serial_and_every_device_answers() {
    {
        let sim = match ports::spawn_pty(world(3), PtyConfig::default()) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("skipping: no pseudo-terminals here: {e}");
                return;
            }
        };
        let open = |path: &str| {
            tokio_serial::SerialStream::open(&tokio_serial::new(path, 115_200))
                .expect("open the slave side")
        };
        let (mut ptu, mut lrf, mut rmld) = (
            open(&sim.paths.ptu_serial),
            open(&sim.paths.lrf_serial),
            open(&sim.paths.rmld_serial),
        );
        let want = expected_range(sim.control.pose_deg());
        timeout(
            Duration::from_secs(5),
            talk_to_every_device(&mut ptu, &mut lrf, &mut rmld, want),
        )
        .await
        .expect("every device answers within 5 s");
    }
}

#[tokio::test]
async fn socketcan_bridge_when_vcan0_exists() {
    if !std::path::Path::new("/sys/class/net/vcan0").exists() {
        eprintln!(
            "skipping: no vcan0 interface (ip link add dev vcan0 type vcan; ip link set up vcan0)"
        );
        return;
    }
    {
        let sim = ports::spawn_in_memory(world(4), InMemoryConfig::default());
        tokio::spawn(ports::bridge_socketcan(sim.can, "vcan0"));
        let sock = socketcan::tokio::CanSocket::open("vcan0").expect("open vcan0");
        for f in encode_command(1, 5, &PtuCommand::GetState).unwrap() {
            sock.write_frame(f.to_frame::<socketcan::CanFrame>().unwrap())
                .await
                .unwrap();
        }
        let mut rx: Reassembler<4> = Reassembler::new();
        timeout(Duration::from_secs(2), async {
            loop {
                let f = sock.read_frame().await.unwrap();
                let f = apache_protocol::can::CanFrame::from_frame(&f).unwrap();
                if let Ok(Some(CanMessage::Reply {
                    reply: PtuReply::State(_),
                    ..
                })) = rx.push(&f)
                {
                    return;
                }
            }
        })
        .await
        .expect("State over vcan0");
    }
}

#[test]
fn the_world_and_its_handles_are_send() {
    fn send<T: Send + 'static>() {}
    send::<World>();
    send::<ports::SimControl>();
    send::<ports::SimHandles>();
    send::<ports::SimRunner<tokio::io::DuplexStream>>();
}
