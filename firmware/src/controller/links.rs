//! The controller's links: polling the serial port and the CAN bus, dispatching the
//! commands they carry, answering on the link each came from, and telemetry.

use apache_protocol::can::{encode_reply, CanFrame, CanMessage};
use apache_protocol::frame::{self, FrameDecoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{NackCode, PtuCommand, PtuReply};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};

use super::Controller;
use crate::hw::{AxisIo, CanBus};
use crate::link::{Link, TxRing};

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
}

impl SerialState {
    /// Nothing received, nothing to send.
    pub(super) fn new() -> Self {
        Self {
            decoder: FrameDecoder::new(),
            tx: TxRing::new(),
            active: false,
            tx_seq: 0,
        }
    }
}

impl<PAN, TILT, ESTOP, SER, CAN> Controller<PAN, TILT, ESTOP, SER, CAN>
where
    PAN: AxisIo,
    TILT: AxisIo,
    ESTOP: InputPin,
    SER: Read + ReadReady + Write + WriteReady,
    CAN: CanBus<Frame = CanFrame>,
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
                let got = match self.serial.decoder.push(b) {
                    None => continue,
                    Some(Ok(raw)) => Ok((raw.seq, frame::decode::<PtuCommand>(raw))),
                    Some(Err(e)) => Err(e),
                };
                match got {
                    Ok((seq, Ok((_, cmd)))) => self.dispatch(Link::Serial, seq, cmd),
                    Ok((seq, Err(_))) => {
                        // Intact frame, but not a command we understand.
                        self.stats.serial_bad_payload =
                            self.stats.serial_bad_payload.saturating_add(1);
                        self.refuse_bad_frame(Link::Serial, seq);
                    }
                    Err(_) => {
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
                    self.dispatch(Link::Can, seq, command);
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
                let mut buf = [0u8; MAX_PTU_FRAME];
                let seq = self.serial.tx_seq;
                self.serial.tx_seq = seq.wrapping_add(1);
                let ok = match frame::encode(seq, &reply, &mut buf) {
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
