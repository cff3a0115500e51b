//! The signed PTU link and the non-volatile E-stop latch, on fake hardware: with a key,
//! unsigned, forged and replayed frames are refused and counted and never move the head,
//! change its limits or feed its watchdog; the E-stop latch and the replay floor survive
//! a reset through the store.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    missing_docs
)]

mod fake;

use apache_firmware::{Config, Controller, LinkKey, RamStore};
use apache_protocol::can::{encode_command, CanMessage, Reassembler};
use apache_protocol::frame::{encode, encode_signed, Decoder, FrameDecoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{
    Limits, NackCode, PtuCommand, PtuReply, StateFlags, PTU_FIRMWARE_LINK_ID, PTU_HOST_LINK_ID,
};
use apache_protocol::sign::{Key, SignError, Signer, Verifier};
use fake::{FakeAxis, FakeCan, FakeEstop, FakeHardware, FakeSerial};

const KEY: [u8; 32] = [0x42; 32];

type Keyed = Controller<FakeAxis, FakeAxis, FakeEstop, FakeSerial, FakeCan, RamStore>;

fn config(key: Option<[u8; 32]>) -> Config {
    let mut cfg = fake::fake_config();
    cfg.link_key = key.map(LinkKey);
    cfg
}

fn hardware() -> FakeHardware {
    fake::fake_hardware(2.0, 0.0).0
}

fn keyed(store: RamStore) -> Keyed {
    Controller::with_store(config(Some(KEY)), hardware(), store).unwrap()
}

/// The host's signer, its counters from a clock-like start.
fn host(start: u64) -> Signer {
    Signer::new(Key::new(KEY), PTU_HOST_LINK_ID, start)
}

fn tick(c: &mut Keyed) {
    c.step(1e-3);
    let hw = c.hardware_mut();
    hw.pan.integrate(1e-3);
    hw.tilt.integrate(1e-3);
}

fn signed(signer: &mut Signer, seq: u16, cmd: &PtuCommand) -> Vec<u8> {
    let mut buf = [0u8; MAX_PTU_FRAME];
    let n = encode_signed(seq, cmd, signer, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn unsigned(seq: u16, cmd: &PtuCommand) -> Vec<u8> {
    let mut buf = [0u8; MAX_PTU_FRAME];
    let n = encode(seq, cmd, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// Feeds `bytes`, runs one period, and returns the Acks/Nacks that came back.
fn exchange(c: &mut Keyed, bytes: &[u8]) -> Vec<PtuReply> {
    c.hardware_mut().serial.rx.extend(bytes);
    tick(c);
    let mut dec: Decoder<PtuReply, MAX_PTU_FRAME> = Decoder::new();
    let out: Vec<u8> = c.hardware_mut().serial.tx.drain().collect();
    out.iter()
        .filter_map(|&b| dec.push(b))
        .map(|r| r.unwrap().1)
        .filter(|r| !matches!(r, PtuReply::State(_)))
        .collect()
}

fn nack(seq: u16, code: NackCode) -> Vec<PtuReply> {
    vec![PtuReply::Nack { seq, code }]
}

fn ack(seq: u16) -> Vec<PtuReply> {
    vec![PtuReply::Ack { seq }]
}

/// Homes a keyed controller over the signed link, heartbeating as `session`.
fn home(c: &mut Keyed, s: &mut Signer, session: u32) {
    let hb = PtuCommand::Heartbeat { session };
    assert_eq!(exchange(c, &signed(s, 1, &hb)), ack(1));
    assert_eq!(exchange(c, &signed(s, 2, &PtuCommand::Home)), ack(2));
    for i in 0..8000u32 {
        if i % 50 == 0 {
            exchange(c, &signed(s, 3, &hb));
        } else {
            tick(c);
        }
        if c.homed() {
            return;
        }
    }
    panic!("not homed");
}

#[test]
fn with_a_key_only_fresh_signed_frames_are_run() {
    let mut c = keyed(RamStore::default());
    assert!(c.link_signed());
    let mut s = host(1_000);
    home(&mut c, &mut s, 9);
    let before = *c.limits();
    let foreign = Limits {
        max_vel: 10_000,
        ..before
    };
    // Unsigned: refused, not run, counted.
    let set = PtuCommand::SetLimits(foreign);
    assert_eq!(
        exchange(&mut c, &unsigned(20, &set)),
        nack(20, NackCode::Unauthenticated)
    );
    assert_eq!(*c.limits(), before);
    // Signed with another key: a bad tag.
    let mut forger = Signer::new(Key::new([7; 32]), PTU_HOST_LINK_ID, 5_000_000);
    assert_eq!(
        exchange(&mut c, &signed(&mut forger, 21, &set)),
        nack(21, NackCode::Unauthenticated)
    );
    // The right key but another link id (a frame signed for another sender): refused.
    let mut other = Signer::new(Key::new(KEY), PTU_HOST_LINK_ID + 1, 5_000_000);
    assert_eq!(
        exchange(&mut c, &signed(&mut other, 22, &set)),
        nack(22, NackCode::Unauthenticated)
    );
    assert_eq!(*c.limits(), before);
    // Signed by the host: run. The same bytes again: a replay, refused.
    let frame = signed(&mut s, 23, &set);
    assert_eq!(exchange(&mut c, &frame), ack(23));
    assert_eq!(*c.limits(), foreign);
    let back = signed(&mut s, 24, &PtuCommand::SetLimits(before));
    assert_eq!(exchange(&mut c, &back), ack(24));
    assert_eq!(
        exchange(&mut c, &frame),
        nack(23, NackCode::Unauthenticated)
    );
    assert_eq!(*c.limits(), before);
    // An unsigned motion command never moves the head.
    let pan0 = c.position_deg()[0];
    let jog = PtuCommand::Velocity {
        pan: 20_000,
        tilt: 0,
    };
    assert_eq!(
        exchange(&mut c, &unsigned(25, &jog)),
        nack(25, NackCode::Unauthenticated)
    );
    for i in 0..200u32 {
        if i % 50 == 0 {
            exchange(
                &mut c,
                &signed(&mut s, 26, &PtuCommand::Heartbeat { session: 9 }),
            );
        } else {
            tick(&mut c);
        }
    }
    assert!((c.position_deg()[0] - pan0).abs() < 0.01);
    let auth = c.link_auth().unwrap();
    assert_eq!(
        (auth.unsigned, auth.bad_tag, auth.stale, auth.wrong_link),
        (2, 1, 1, 1)
    );
    assert_eq!(c.stats().serial_unauthenticated, 5);
}

#[test]
fn unsigned_heartbeats_do_not_feed_the_watchdog() {
    let mut c = keyed(RamStore::default());
    let mut s = host(1_000);
    home(&mut c, &mut s, 9);
    let hb = PtuCommand::Heartbeat { session: 9 };
    // Only unsigned copies of the session's heartbeat from now on: the watchdog trips.
    for i in 0..400u32 {
        if i % 50 == 0 {
            assert_eq!(
                exchange(&mut c, &unsigned(30, &hb)),
                nack(30, NackCode::Unauthenticated)
            );
        } else {
            tick(&mut c);
        }
    }
    assert!(c.state().flags.has(StateFlags::WATCHDOG));
    assert_eq!(c.session(), None);
}

#[test]
fn with_a_key_can_carries_only_stops_and_state() {
    let mut c = keyed(RamStore::default());
    let node = c.config().node_id;
    for (seq, cmd, want) in [
        (
            1u16,
            PtuCommand::Heartbeat { session: 1 },
            Some(NackCode::Unauthenticated),
        ),
        (2, PtuCommand::ClearEStop, Some(NackCode::Unauthenticated)),
        (
            3,
            PtuCommand::SetLimits(*c.limits()),
            Some(NackCode::Unauthenticated),
        ),
        (4, PtuCommand::GetState, None),
        (5, PtuCommand::EStop, None),
        (6, PtuCommand::ClearEStop, Some(NackCode::Unauthenticated)),
    ] {
        for f in encode_command(node, seq, &cmd).unwrap().iter() {
            c.hardware_mut().can.rx.push_back(*f);
        }
        tick(&mut c);
        let mut rx: Reassembler<1> = Reassembler::new();
        let replies: Vec<PtuReply> = c
            .hardware_mut()
            .can
            .tx
            .drain(..)
            .filter_map(|f| match rx.push(&f) {
                Ok(Some(CanMessage::Reply { reply, .. })) => Some(reply),
                _ => None,
            })
            .filter(|r| !matches!(r, PtuReply::State(_)))
            .collect();
        let expect = match want {
            Some(code) => nack(seq, code),
            None => ack(seq),
        };
        assert_eq!(replies, expect, "{cmd:?}");
    }
    // The CAN E-stop latched and the unsigned clear did not release it.
    assert!(c.estop_command_latched());
    assert_eq!(c.stats().can_unauthenticated, 4);
}

#[test]
fn without_a_key_unsigned_frames_run_as_before() {
    let mut c = Controller::with_store(config(None), hardware(), RamStore::default()).unwrap();
    assert!(!c.link_signed());
    c.hardware_mut()
        .serial
        .rx
        .extend(&unsigned(1, &PtuCommand::Heartbeat { session: 3 }));
    c.step(1e-3);
    assert_eq!(c.session(), Some(3));
    assert_eq!(c.link_auth(), None);
}

/// A simulated reset: the controller is rebuilt around the same store, the serial
/// buffers lost.
fn reset(c: Keyed) -> Keyed {
    let (mut hw, store) = c.into_parts();
    hw.serial = FakeSerial::default();
    Controller::with_store(config(Some(KEY)), hw, store).unwrap()
}

#[test]
fn the_estop_latch_survives_a_reset_until_a_signed_clear() {
    let mut c = keyed(RamStore::default());
    let mut s = host(1_000);
    home(&mut c, &mut s, 9);
    assert_eq!(
        exchange(&mut c, &signed(&mut s, 40, &PtuCommand::EStop)),
        ack(40)
    );
    let writes = c.nv_store().writes;
    let mut c = reset(c);
    // Latched at power-up and reported in the telemetry; the reset did not write it again
    // as clear (one more record: the boot count).
    assert!(c.estop_command_latched());
    assert!(c.state().flags.has(StateFlags::ESTOP));
    assert_eq!(c.nv_store().writes, writes + 1);
    assert_eq!(c.nv_state().boots, 2);
    let hb = PtuCommand::Heartbeat { session: 10 };
    assert_eq!(exchange(&mut c, &signed(&mut s, 41, &hb)), ack(41));
    assert_eq!(
        exchange(&mut c, &signed(&mut s, 42, &PtuCommand::Home)),
        nack(42, NackCode::EStopLatched)
    );
    // Neither an unsigned clear, nor ClearFault, nor a second reset releases it.
    assert_eq!(
        exchange(&mut c, &unsigned(43, &PtuCommand::ClearEStop)),
        nack(43, NackCode::Unauthenticated)
    );
    assert_eq!(
        exchange(&mut c, &signed(&mut s, 44, &PtuCommand::ClearFault)),
        ack(44)
    );
    let mut c = reset(c);
    assert!(c.estop_command_latched());
    assert_eq!(
        exchange(&mut c, &signed(&mut s, 45, &PtuCommand::ClearEStop)),
        ack(45)
    );
    let c = reset(c);
    assert!(!c.estop_command_latched());
    assert!(!c.state().flags.has(StateFlags::ESTOP));
}

#[test]
fn frames_captured_before_a_reset_are_refused_after_it() {
    let mut c = keyed(RamStore::default());
    let mut s = host(1_000);
    let hb = PtuCommand::Heartbeat { session: 9 };
    let captured = signed(&mut s, 50, &hb);
    assert_eq!(exchange(&mut c, &captured), ack(50));
    // The floor is written at most once per `nv_persist_ms` (1 s): run past it.
    for i in 0..1100u32 {
        if i % 50 == 0 {
            exchange(&mut c, &signed(&mut s, 51, &hb));
        } else {
            tick(&mut c);
        }
    }
    let floor = c.nv_state().floor;
    assert!(floor > 1_001, "{floor}");
    let mut c = reset(c);
    assert_eq!(
        exchange(&mut c, &captured),
        nack(50, NackCode::Unauthenticated)
    );
    assert_eq!(c.session(), None);
    // The host's next frame is newer than everything before the reset.
    assert_eq!(exchange(&mut c, &signed(&mut s, 52, &hb)), ack(52));
    assert_eq!(c.session(), Some(9));
}

#[test]
fn an_unreadable_store_starts_latched() {
    let c = keyed(RamStore {
        failing: true,
        ..RamStore::default()
    });
    assert!(c.estop_command_latched());
    assert!(c.nv_errors() > 0);
}

/// Every frame the firmware sent since the last call, as (signature check, reply), checked
/// with `verifier` as the host checks them.
fn sent_checked(
    c: &mut Keyed,
    verifier: &mut Verifier<1>,
) -> Vec<(Result<(), SignError>, PtuReply)> {
    let out: Vec<u8> = c.hardware_mut().serial.tx.drain().collect();
    let mut dec: FrameDecoder<MAX_PTU_FRAME> = FrameDecoder::new();
    let mut got = Vec::new();
    for b in out {
        if let Some(raw) = dec.push(b) {
            let raw = raw.unwrap();
            let check = raw.verify(verifier);
            let (_, reply) = apache_protocol::frame::decode::<PtuReply>(raw).unwrap();
            got.push((check, reply));
        }
    }
    got
}

#[test]
fn with_a_key_replies_and_telemetry_are_signed_and_never_reuse_a_counter() {
    let mut c = keyed(RamStore::default());
    let mut s = host(1_000);
    let mut v: Verifier<1> = Verifier::new(Key::new(KEY), 0).only_from(PTU_FIRMWARE_LINK_ID);
    let hb = PtuCommand::Heartbeat { session: 9 };
    let rate = PtuCommand::SetTelemetryRate { hz: 100 };
    c.hardware_mut().serial.rx.extend(&signed(&mut s, 1, &rate));
    c.hardware_mut().serial.rx.extend(&signed(&mut s, 2, &hb));
    let mut replies = Vec::new();
    for i in 0..200u32 {
        if i % 50 == 49 {
            c.hardware_mut().serial.rx.extend(&signed(&mut s, 3, &hb));
        }
        tick(&mut c);
        replies.extend(sent_checked(&mut c, &mut v));
    }
    // Acks and telemetry, every one signed as the firmware with a fresh counter.
    assert!(replies
        .iter()
        .any(|(_, r)| matches!(r, PtuReply::Ack { seq: 1 })));
    let states = replies
        .iter()
        .filter(|(_, r)| matches!(r, PtuReply::State(_)))
        .count();
    assert!(states >= 15, "{states} telemetry frames");
    for (check, reply) in &replies {
        assert_eq!(*check, Ok(()), "{reply:?}");
    }
    // A refused (unsigned) command's Nack is signed too: a forger cannot fake refusals.
    c.hardware_mut()
        .serial
        .rx
        .extend(&unsigned(4, &PtuCommand::Home));
    tick(&mut c);
    let got = sent_checked(&mut c, &mut v);
    assert!(got.contains(&(
        Ok(()),
        PtuReply::Nack {
            seq: 4,
            code: NackCode::Unauthenticated
        }
    )));
    let high = v.high_water();
    assert!(high > 0);
    // After a reset the firmware continues above every counter it used: the host's
    // verifier (not reset) accepts its frames at once.
    let mut c = reset(c);
    assert!(c.nv_state().tx_reserved > high, "{:?}", c.nv_state());
    c.hardware_mut().serial.rx.extend(&signed(&mut s, 5, &rate));
    for _ in 0..20 {
        tick(&mut c);
    }
    let after = sent_checked(&mut c, &mut v);
    assert!(!after.is_empty());
    for (check, reply) in &after {
        assert_eq!(*check, Ok(()), "after the reset: {reply:?}");
    }
    assert!(v.high_water() > high);
}

#[test]
fn reply_counters_are_reserved_in_blocks_and_a_failing_store_sends_nothing_signed() {
    use apache_firmware::nv::TX_BLOCK;
    let mut c = keyed(RamStore::default());
    let reserved = c.nv_state().tx_reserved;
    assert_eq!(reserved, TX_BLOCK, "one block reserved in the boot write");
    let writes = c.nv_store().writes;
    let mut s = host(1_000);
    let rate = PtuCommand::SetTelemetryRate { hz: 1000 };
    c.hardware_mut().serial.rx.extend(&signed(&mut s, 1, &rate));
    // 900 frames (inside the 1 s before the host's floor is written): well inside the
    // block, no write for the counter.
    for _ in 0..900 {
        tick(&mut c);
        c.hardware_mut().serial.tx.clear();
    }
    assert_eq!(c.nv_store().writes, writes);
    // Without a key nothing is reserved.
    let open = Controller::with_store(config(None), hardware(), RamStore::default()).unwrap();
    assert_eq!(open.nv_state().tx_reserved, 0);
    // A store that cannot be written reserves nothing: the keyed firmware stays silent
    // rather than sign with a counter it could use again after a reset.
    let mut broken = keyed(RamStore {
        failing: true,
        ..RamStore::default()
    });
    let mut s = host(5_000);
    broken
        .hardware_mut()
        .serial
        .rx
        .extend(&signed(&mut s, 1, &rate));
    for _ in 0..10 {
        tick(&mut broken);
    }
    assert_eq!(broken.hardware_mut().serial.tx.drain().count(), 0);
    assert!(broken.stats().serial_tx_unreserved > 0);
}
