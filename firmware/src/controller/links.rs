//! The controller's links: polling the serial port and the CAN bus, dispatching the
//! commands they carry, answering on the link each came from, and telemetry.
//!
//! With a link key ([`crate::Config::link_key`]) every serial frame must be signed by the
//! host as [`PTU_HOST_LINK_ID`] with a counter above the last accepted one (and above the
//! floor kept in the non-volatile store across resets); anything else is answered
//! `Nack(Unauthenticated)`, counted, and never reaches the command handler, so it neither
//! moves the head, nor changes its limits, nor feeds the watchdog. CAN frames carry no
//! signature: with a key, CAN takes only `Stop`, `EStop` and `GetState`.
//!
//! With a key the firmware also signs every serial frame it sends (replies and telemetry)
//! as [`PTU_FIRMWARE_LINK_ID`], so a device on the line cannot feed the host a forged pose or
//! E-stop state. Its counter continues across resets from the block reserved in the
//! non-volatile store ([`crate::nv::TX_BLOCK`]); a frame the store could not reserve a
//! counter for is not sent (the host then sees silence, never a reused counter).

use apache_protocol::can::{encode_reply, CanFrame, CanMessage};
use apache_protocol::frame::{self, FrameDecoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{
    NackCode, PtuCommand, PtuReply, PTU_FIRMWARE_LINK_ID, PTU_HOST_LINK_ID,
};
use apache_protocol::sign::{Key, Signer, Verifier};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};

use super::Controller;
use crate::config::LinkKey;
use crate::hw::{AxisIo, CanBus};
use crate::link::{Link, TxRing};
use crate::nv::NvStore;

/// Serial bytes read per control step at most (bounds the step's cost; 64 kB/s at 1 kHz).
const RX_BUDGET: usize = 64;
/// CAN frames taken per control step at most.
const CAN_BUDGET: usize = 8;
/// The serial link's receive and transmit state.
#[derive(Debug, Clone)]
pub(super) struct SerialState {
    pub(super) decoder: FrameDecoder<MAX_PTU_FRAME>,
    pub(super) tx: TxRing,
    /// A valid frame has arrived: telemetry goes out on this link.
    pub(super) active: bool,
    /// Sequence number of the next outgoing frame.
    pub(super) tx_seq: u16,
    /// With a link key: the verifier of the host's signatures.
    pub(super) auth: Option<Verifier<1>>,
    /// With a link key: signs the firmware's own frames.
    pub(super) signer: Option<Signer>,
}

impl SerialState {
    /// Nothing received, nothing to send; if `key` is set, signed frames only, with
    /// counters above `floor`, and its own frames signed with counters above `tx_start`.
    pub(super) fn new(key: Option<LinkKey>, floor: u64, tx_start: u64) -> Self {
        Self {
            decoder: FrameDecoder::new(),
            tx: TxRing::new(),
            active: false,
            tx_seq: 0,
            auth: key.map(|k| Verifier::new(Key::new(k.0), floor).only_from(PTU_HOST_LINK_ID)),
            signer: key.map(|k| Signer::new(Key::new(k.0), PTU_FIRMWARE_LINK_ID, tx_start)),
        }
    }

    /// The counter the next signed frame will carry (`None` without a key).
    pub(super) fn next_tx_counter(&self) -> Option<u64> {
        self.signer.as_ref().map(|s| s.counter().saturating_add(1))
    }

    /// The highest counter accepted (0 without a key).
    pub(super) fn high_water(&self) -> u64 {
        self.auth.as_ref().map_or(0, |v| v.high_water())
    }
}

/// Whether `cmd` may run without a signature on a keyed PTU: it only stops the head or
/// reads its state.
fn safe_unsigned(cmd: &PtuCommand) -> bool {
    matches!(
        cmd,
        PtuCommand::Stop | PtuCommand::EStop | PtuCommand::GetState
    )
}

impl<PAN, TILT, ESTOP, SER, CAN, NV> Controller<PAN, TILT, ESTOP, SER, CAN, NV>
where
    PAN: AxisIo,
    TILT: AxisIo,
    ESTOP: InputPin,
    SER: Read + ReadReady + Write + WriteReady,
    CAN: CanBus<Frame = CanFrame>,
    NV: NvStore,
{
    pub(super) fn poll_serial(&mut self) {
        let mut budget = RX_BUDGET;
        let mut buf = [0u8; RX_BUDGET];
        while budget > 0 {
            match self.hw.serial.read_ready() {
                Ok(true) => {}
                Ok(false) => break,
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    break;
                }
            }
            let chunk = buf.get_mut(..budget).unwrap_or(&mut []);
            let n = match self.hw.serial.read(chunk) {
                Ok(0) => break,
                Ok(n) => n.min(budget),
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    break;
                }
            };
            budget = budget.saturating_sub(n);
            for i in 0..n {
                let Some(&b) = buf.get(i) else { break };
                let serial = &mut self.serial;
                let got = match serial.decoder.push(b) {
                    None => continue,
                    Some(Ok(raw)) => {
                        // The signature first: an unauthenticated payload is not even parsed.
                        let authentic = serial.auth.as_mut().is_none_or(|v| raw.verify(v).is_ok());
                        if authentic {
                            Ok((raw.seq, frame::decode::<PtuCommand>(raw)))
                        } else {
                            Err(Some(raw.seq))
                        }
                    }
                    Some(Err(_)) => Err(None),
                };
                match got {
                    Ok((seq, Ok((_, cmd)))) => self.dispatch(Link::Serial, seq, cmd),
                    Ok((seq, Err(_))) => {
                        // Intact frame, but not a command we understand.
                        self.stats.serial_bad_payload =
                            self.stats.serial_bad_payload.saturating_add(1);
                        self.refuse_bad_frame(Link::Serial, seq);
                    }
                    Err(Some(seq)) => {
                        self.stats.serial_unauthenticated =
                            self.stats.serial_unauthenticated.saturating_add(1);
                        let code = NackCode::Unauthenticated;
                        self.send(Link::Serial, PtuReply::Nack { seq, code });
                    }
                    Err(None) => {
                        self.stats.serial_dropped = self.stats.serial_dropped.saturating_add(1);
                    }
                }
            }
        }
    }

    pub(super) fn poll_can(&mut self) {
        for _ in 0..CAN_BUDGET {
            let Some(f) = self.hw.can.receive() else {
                break;
            };
            if f.node() != self.cfg.node_id {
                continue;
            }
            match self.can_rx.push(&f) {
                Ok(None) => {}
                Ok(Some(CanMessage::Command { node, seq, command }))
                    if node == self.cfg.node_id =>
                {
                    if self.serial.auth.is_some() && !safe_unsigned(&command) {
                        self.stats.can_unauthenticated =
                            self.stats.can_unauthenticated.saturating_add(1);
                        let code = NackCode::Unauthenticated;
                        self.send(Link::Can, PtuReply::Nack { seq, code });
                    } else {
                        self.dispatch(Link::Can, seq, command);
                    }
                }
                Ok(Some(_)) => {
                    // Replies addressed to our id come from another talker; not for us.
                }
                Err(_) => {
                    self.stats.can_errors = self.stats.can_errors.saturating_add(1);
                    if let Some(seq) = can_first_frame_seq(&f) {
                        self.refuse_bad_frame(Link::Can, seq);
                    }
                }
            }
        }
    }

    /// Handles a command that arrived on `link` in the frame numbered `seq` and answers it
    /// there: `Ack` or `Nack`, and after an accepted `GetState` the state itself.
    fn dispatch(&mut self, link: Link, seq: u16, cmd: PtuCommand) {
        self.mark_active(link);
        let r = self.handle(cmd);
        let reply = match r {
            Ok(()) => PtuReply::Ack { seq },
            Err(code) => PtuReply::Nack { seq, code },
        };
        self.send(link, reply);
        if r.is_ok() && cmd == PtuCommand::GetState {
            self.send(link, PtuReply::State(self.state()));
        }
    }

    /// Answers an intact frame numbered `seq` whose payload is not a command.
    fn refuse_bad_frame(&mut self, link: Link, seq: u16) {
        self.mark_active(link);
        let code = NackCode::BadFrame;
        self.send(link, PtuReply::Nack { seq, code });
    }

    /// A valid frame arrived on `link`: telemetry goes out there from now on.
    fn mark_active(&mut self, link: Link) {
        match link {
            Link::Serial => self.serial.active = true,
            Link::Can => self.can_active = true,
            Link::Local => {}
        }
    }

    fn send(&mut self, link: Link, reply: PtuReply) {
        match link {
            Link::Serial => {
                self.reserve_tx_counters();
                let reserved = self.nv.saved.tx_reserved;
                if self.serial.next_tx_counter().is_some_and(|c| c > reserved) {
                    // The store refused the reservation: silence, never a reusable counter.
                    self.stats.serial_tx_unreserved =
                        self.stats.serial_tx_unreserved.saturating_add(1);
                    return;
                }
                let mut buf = [0u8; MAX_PTU_FRAME];
                let seq = self.serial.tx_seq;
                self.serial.tx_seq = seq.wrapping_add(1);
                let encoded = match self.serial.signer.as_mut() {
                    Some(signer) => frame::encode_signed(seq, &reply, signer, &mut buf),
                    None => frame::encode(seq, &reply, &mut buf),
                };
                let ok = match encoded {
                    Ok(n) => buf.get(..n).is_some_and(|b| self.serial.tx.push_all(b)),
                    Err(_) => false,
                };
                if !ok {
                    self.stats.serial_tx_overruns = self.stats.serial_tx_overruns.saturating_add(1);
                }
            }
            Link::Can => match encode_reply(self.cfg.node_id, &reply) {
                Ok(frames) => {
                    for f in &frames {
                        if !self.hw.can.transmit(f) {
                            self.stats.can_tx_overruns =
                                self.stats.can_tx_overruns.saturating_add(1);
                            break;
                        }
                    }
                }
                Err(_) => self.stats.can_tx_overruns = self.stats.can_tx_overruns.saturating_add(1),
            },
            Link::Local => {}
        }
    }

    pub(super) fn flush_serial(&mut self) {
        // Bounded: at most two chunks (the ring wraps once).
        for _ in 0..2 {
            if self.serial.tx.is_empty() {
                return;
            }
            match self.hw.serial.write_ready() {
                Ok(true) => {}
                Ok(false) => return,
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    return;
                }
            }
            match self.hw.serial.write(self.serial.tx.front_chunk()) {
                Ok(n) => self.serial.tx.consume(n),
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    return;
                }
            }
        }
    }

    pub(super) fn telemetry(&mut self, dt_us: u32) {
        if self.telemetry_hz == 0 || !(self.serial.active || self.can_active) {
            self.telemetry_acc_us = 0;
            return;
        }
        let period = 1_000_000u32
            .checked_div(u32::from(self.telemetry_hz))
            .unwrap_or(u32::MAX);
        self.telemetry_acc_us = self.telemetry_acc_us.saturating_add(dt_us);
        if self.telemetry_acc_us < period {
            return;
        }
        // Keep the phase, but never queue a burst after a long gap.
        self.telemetry_acc_us = self.telemetry_acc_us.saturating_sub(period).min(period);
        let st = PtuReply::State(self.state());
        if self.serial.active {
            self.send(Link::Serial, st);
        }
        if self.can_active {
            self.send(Link::Can, st);
        }
    }
}

/// The sequence number of a command's first CAN frame, so a malformed one can be Nacked.
fn can_first_frame_seq(f: &CanFrame) -> Option<u16> {
    use apache_protocol::can::function as fc;
    let first = matches!(
        f.function(),
        fc::STOP | fc::MOVE_A | fc::SWEEP_A | fc::VELOCITY | fc::LIMITS_A | fc::CONTROL
    );
    match f.payload() {
        [lo, hi, ..] if first => Some(u16::from_le_bytes([*lo, *hi])),
        _ => None,
    }
}
