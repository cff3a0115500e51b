//! The world: devices sample the PTU's actual pose, equal seeds give identical runs, and the
//! configured faults take effect.

use apache_hil_sim::faults::{FaultConfig, LinkFaults, PtuEvent, PtuFaultKind, Window};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{Port, World, WorldConfig};
use apache_protocol::frame::{encode, Decoder, MAX_PTU_FRAME};
use apache_protocol::lrf::{LrfCommand, LrfReading};
use apache_protocol::ptu::{PtuCommand, PtuReply};
use apache_protocol::rmld::{RmldCommand, RmldReading};

/// A paper-lab world with `faults` and otherwise default settings.
fn world_with(faults: FaultConfig) -> World {
    World::new(
        Scene::paper_lab(),
        WorldConfig {
            faults,
            ..WorldConfig::default()
        },
    )
}

/// Sends one LRF command sentence to the world.
fn lrf_command(w: &mut World, c: LrfCommand) {
    w.host_write(Port::Lrf, c.format::<64>().unwrap().as_bytes());
}

fn start_streaming(w: &mut World) {
    lrf_command(w, LrfCommand::Continuous);
    w.host_write(
        Port::Rmld,
        RmldCommand::Start.format::<64>().unwrap().as_bytes(),
    );
}

/// All bytes of every port over `seconds` of a streaming run.
fn record(cfg: WorldConfig, seconds: f64) -> [Vec<u8>; 4] {
    let mut w = World::new(Scene::paper_lab(), cfg);
    start_streaming(&mut w);
    let mut frame = [0u8; MAX_PTU_FRAME];
    let n = encode(1, &PtuCommand::GetState, &mut frame).unwrap();
    w.host_write(Port::Ptu, &frame[..n]);
    let mut out: [Vec<u8>; 4] = Default::default();
    let steps = (seconds * 1000.0).round() as u64;
    for _ in 0..steps / 10 {
        w.step(0.01);
        for p in Port::ALL {
            w.host_read(p, &mut out[p.index()]);
        }
    }
    out
}

fn lines(bytes: &[u8]) -> impl Iterator<Item = &[u8]> {
    bytes.split(|&b| b == b'\n').filter(|l| l.len() > 2)
}

#[test]
fn identical_seeds_give_identical_runs() {
    let cfg = |seed| WorldConfig {
        seed,
        ..WorldConfig::default()
    };
    let a = record(cfg(11), 2.0);
    let b = record(cfg(11), 2.0);
    let c = record(cfg(12), 2.0);
    assert_eq!(a, b);
    assert_ne!(
        a[Port::Lrf.index()],
        c[Port::Lrf.index()],
        "different noise for a different seed"
    );
    assert_eq!(lines(&a[Port::Lrf.index()]).count(), 200);
    assert_eq!(lines(&a[Port::Rmld.index()]).count(), 20);
    assert!(!a[Port::Ptu.index()].is_empty(), "PTU telemetry");
}

#[test]
fn lrf_measures_at_the_ptu_actual_pose() {
    let mut w = World::new(Scene::paper_lab(), WorldConfig::default());
    lrf_command(&mut w, LrfCommand::Single);
    w.step(0.02);
    let mut out = Vec::new();
    w.host_read(Port::Lrf, &mut out);
    let r = LrfReading::parse(lines(&out).next().unwrap()).unwrap();
    let (pan, tilt) = w.pose_deg();
    let want = w.scene.probe(pan, tilt, 30.0).hit.unwrap().range_m;
    assert!(
        (r.valid_range_m().unwrap() - want).abs() < 0.025,
        "{r:?} vs {want}"
    );
}

#[test]
fn rmld_silent_window_and_lrf_disconnect() {
    let faults = FaultConfig {
        rmld_silent: vec![Window {
            from_s: 0.5,
            to_s: 1.0,
        }],
        lrf: LinkFaults {
            disconnect: vec![Window {
                from_s: 0.0,
                to_s: 1.0,
            }],
            ..LinkFaults::default()
        },
        ..FaultConfig::default()
    };
    let mut w = world_with(faults);
    start_streaming(&mut w); // the LRF's START is lost: its link is cut until 1 s
    let mut rmld = Vec::new();
    let mut lrf = Vec::new();
    w.step(1.5);
    w.host_read(Port::Rmld, &mut rmld);
    w.host_read(Port::Lrf, &mut lrf);
    // 15 samples in 1.5 s, five of them (0.6..1.0) swallowed by the silent window.
    let seqs: Vec<u32> = lines(&rmld)
        .map(|l| RmldReading::parse(l).unwrap().seq)
        .collect();
    assert_eq!(seqs.len(), 10, "{seqs:?}");
    assert!(lrf.is_empty(), "LRF never got its command");
    lrf_command(&mut w, LrfCommand::Continuous);
    w.step(0.1);
    w.host_read(Port::Lrf, &mut lrf);
    assert_eq!(lines(&lrf).count(), 10);
}

#[test]
fn lossy_link_corrupts_some_lines_only() {
    let faults = FaultConfig {
        lrf: LinkFaults {
            bit_flip_rate: 0.002,
            loss_rate: 0.002,
            ..LinkFaults::default()
        },
        ..FaultConfig::default()
    };
    let mut w = world_with(faults);
    // The command may itself be damaged: repeat it until streaming starts.
    let mut out = Vec::new();
    for _ in 0..20 {
        lrf_command(&mut w, LrfCommand::Continuous);
        w.step(0.01);
        if w.lrf.is_continuous() {
            break;
        }
    }
    w.step(5.0);
    w.host_read(Port::Lrf, &mut out);
    let (ok, bad) = lines(&out).fold((0, 0), |(ok, bad), l| match LrfReading::parse(l) {
        Ok(_) => (ok + 1, bad),
        Err(_) => (ok, bad + 1),
    });
    assert!(ok > 400 && bad > 5, "ok {ok}, bad {bad}");
}

#[test]
fn scheduled_estop_reaches_the_firmware() {
    let faults = FaultConfig {
        ptu_events: vec![PtuEvent {
            kind: PtuFaultKind::Estop,
            axis: 0,
            from_s: 0.2,
            to_s: f64::INFINITY,
        }],
        ..FaultConfig::default()
    };
    let mut w = world_with(faults);
    w.step(0.5);
    let mut frame = [0u8; MAX_PTU_FRAME];
    let n = encode(3, &PtuCommand::GetState, &mut frame).unwrap();
    let mut out = Vec::new();
    w.host_read(Port::Ptu, &mut out);
    out.clear();
    w.host_write(Port::Ptu, &frame[..n]);
    w.step(0.05);
    w.host_read(Port::Ptu, &mut out);
    let mut dec: Decoder<PtuReply, MAX_PTU_FRAME> = Decoder::new();
    let last = out
        .iter()
        .filter_map(|&b| dec.push(b))
        .filter_map(|r| match r {
            Ok((_, PtuReply::State(s))) => Some(s),
            _ => None,
        })
        .last()
        .expect("State telemetry");
    assert!(
        last.flags.has(apache_protocol::ptu::StateFlags::ESTOP),
        "{last:?}"
    );
}

#[test]
fn paper_lab_cell_reads_above_1000_ppm_m_on_the_rmld() {
    // Park the beam on the sample cell by driving the device directly at that pose.
    let s = Scene::paper_lab();
    let c = s.gas[0].center() - s.head.position;
    let pan = c.y.atan2(c.x).to_degrees();
    let tilt = (c.z / c.xy().norm()).atan().to_degrees();
    let cfg = apache_hil_sim::rmld::RmldConfig {
        autostart: true,
        ..Default::default()
    };
    let mut r = apache_hil_sim::rmld::Rmld::new(cfg, 5);
    for ms in 1..=1000 {
        r.step(f64::from(ms) / 1000.0, pan, tilt, &s);
    }
    let mut out = Vec::new();
    r.drain_tx(&mut out);
    let vals: Vec<f64> = lines(&out)
        .map(|l| {
            RmldReading::parse(l)
                .unwrap()
                .values_ppm_m()
                .next()
                .unwrap()
        })
        .collect();
    assert_eq!(vals.len(), 10);
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    // The footprint (3.8 cm radius at 4.1 m) averages chords of the 6 cm cell: ~1600.
    assert!(mean > 1000.0 && mean < 1810.0, "{mean}");
}

/// A firmware reset keeps the non-volatile store: an E-stop latched before it is latched
/// after it, and the reset forgets homing and the session.
#[test]
fn a_firmware_reset_keeps_the_estop_latch() {
    let mut w = World::new(Scene::paper_lab(), WorldConfig::default());
    w.ptu.step(0.01);
    assert!(!w.ptu.controller().estop_command_latched());
    let mut frame = [0u8; MAX_PTU_FRAME];
    let n = encode(1, &PtuCommand::EStop, &mut frame).unwrap();
    w.ptu.push_rx(&frame[..n]);
    w.ptu.step(0.01);
    assert!(w.ptu.controller().estop_command_latched());
    w.ptu.reset();
    assert_eq!(w.ptu.resets(), 1);
    assert!(w.ptu.controller().estop_command_latched());
    assert!(!w.ptu.controller().homed());
    assert_eq!(w.ptu.controller().nv_state().boots, 2);
}
