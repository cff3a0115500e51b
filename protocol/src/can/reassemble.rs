//! Reassembly of multi-frame sequences into PTU-link messages.

use embedded_can::StandardId;

use super::{function, op, CanError, CanFrame, CanMessage, R, STOP_KIND_ESTOP, SWEEP_QUEUED};
use crate::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags,
};

/// What a node's partial sequence holds so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Partial {
    MoveA {
        seq: u16,
        target: PanTilt,
    },
    SweepA {
        seq: u16,
        from: PanTilt,
    },
    SweepB {
        seq: u16,
        from: PanTilt,
        to: PanTilt,
    },
    LimitsA {
        seq: u16,
        min: PanTilt,
    },
    LimitsB {
        seq: u16,
        min: PanTilt,
        max: PanTilt,
    },
    KeepOutA {
        seq: u16,
        slot: u8,
    },
    KeepOutB {
        seq: u16,
        slot: u8,
        min: PanTilt,
    },
    StateA {
        time_us: u32,
        flags: StateFlags,
        fault: FaultCode,
    },
    StateB {
        time_us: u32,
        flags: StateFlags,
        fault: FaultCode,
        position: PanTilt,
    },
}

/// Result of decoding one frame on its own.
enum Step {
    Done(CanMessage),
    /// A first frame: starts (or restarts) a sequence.
    Start(Partial),
    /// A continuation: needs the node's pending partial.
    Continue,
}

/// Reassembles multi-frame sequences, keeping one partial sequence for each of up to `N`
/// nodes (firmware: `N = 1`; a host on a bus with several PTUs: one slot per PTU).
#[derive(Debug, Clone)]
pub struct Reassembler<const N: usize> {
    slots: [Option<(u8, Partial)>; N],
}

impl<const N: usize> Default for Reassembler<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Reassembler<N> {
    /// A reassembler with no pending sequence.
    pub const fn new() -> Self {
        Reassembler { slots: [None; N] }
    }

    /// Drops every pending partial sequence (e.g. after a bus-off).
    pub fn reset(&mut self) {
        self.slots = [None; N];
    }

    /// Decodes one frame: a complete message, `None` for the first frames of a sequence, or
    /// an error. Frames of unknown function codes come back as [`CanMessage::Unknown`].
    pub fn push(&mut self, frame: &CanFrame) -> Result<Option<CanMessage>, CanError> {
        let node = frame.node();
        if frame.id > StandardId::MAX.as_raw() {
            return Err(CanError::NotStandardData);
        }
        if frame.len > 8 {
            return Err(CanError::BadLength);
        }
        match decode_alone(frame)? {
            Step::Done(msg) => Ok(Some(msg)),
            Step::Start(p) => {
                let interrupted = self.take(node).is_some();
                self.store(node, p)?;
                if interrupted {
                    Err(CanError::Interrupted)
                } else {
                    Ok(None)
                }
            }
            Step::Continue => {
                let partial = self.take(node).ok_or(CanError::UnexpectedFrame)?;
                match continue_with(partial, frame)? {
                    Ok(msg) => Ok(Some(msg)),
                    Err(next) => {
                        self.store(node, next)?;
                        Ok(None)
                    }
                }
            }
        }
    }

    fn take(&mut self, node: u8) -> Option<Partial> {
        self.slots
            .iter_mut()
            .find(|s| matches!(s, Some((n, _)) if *n == node))?
            .take()
            .map(|s| s.1)
    }

    fn store(&mut self, node: u8, p: Partial) -> Result<(), CanError> {
        let slot = self
            .slots
            .iter_mut()
            .find(|s| s.is_none())
            .ok_or(CanError::TooManyNodes)?;
        *slot = Some((node, p));
        Ok(())
    }
}

/// Decodes a frame that stands alone, or recognises a first/continuation frame.
fn decode_alone(frame: &CanFrame) -> Result<Step, CanError> {
    use function::*;
    let node = frame.node();
    let data = frame.payload();
    let cmd = |seq, command| Step::Done(CanMessage::Command { node, seq, command });
    let reply = |reply| Step::Done(CanMessage::Reply { node, reply });
    Ok(match frame.function() {
        STOP => match data {
            [a, b] => cmd(u16::from_le_bytes([*a, *b]), PtuCommand::Stop),
            [a, b, STOP_KIND_ESTOP] => cmd(u16::from_le_bytes([*a, *b]), PtuCommand::EStop),
            [_, _, _] => return Err(CanError::BadData),
            _ => return Err(CanError::BadLength),
        },
        MOVE_A | SWEEP_A | LIMITS_A | VELOCITY => {
            let mut r = R::new(data, 8)?;
            let seq = r.u16();
            let p = r.pan_tilt24();
            match frame.function() {
                MOVE_A => Step::Start(Partial::MoveA { seq, target: p }),
                SWEEP_A => Step::Start(Partial::SweepA { seq, from: p }),
                LIMITS_A => Step::Start(Partial::LimitsA { seq, min: p }),
                _ => cmd(
                    seq,
                    PtuCommand::Velocity {
                        pan: p.pan,
                        tilt: p.tilt,
                    },
                ),
            }
        }
        MOVE_B | SWEEP_B | SWEEP_C | LIMITS_B | LIMITS_C | STATE_B | STATE_C => Step::Continue,
        CONTROL => {
            let (seq, op) = match data {
                [a, b, op, ..] => (u16::from_le_bytes([*a, *b]), *op),
                _ => return Err(CanError::BadLength),
            };
            let simple = |c| {
                if data.len() == 3 {
                    Ok(cmd(seq, c))
                } else {
                    Err(CanError::BadLength)
                }
            };
            match op {
                op::HOME => simple(PtuCommand::Home)?,
                op::CLEAR_FAULT => simple(PtuCommand::ClearFault)?,
                op::HEARTBEAT => {
                    let mut r = R::new(data, 7)?;
                    let seq = r.u16();
                    let _op = r.u8();
                    cmd(seq, PtuCommand::Heartbeat { session: r.u32() })
                }
                op::CLEAR_ESTOP => simple(PtuCommand::ClearEStop)?,
                op::SET_KEEP_OUT => {
                    let mut r = R::new(data, 5)?;
                    let seq = r.u16();
                    let _op = r.u8();
                    let slot = r.u8();
                    match r.u8() {
                        0 => cmd(seq, PtuCommand::SetKeepOut { slot, area: None }),
                        1 => Step::Start(Partial::KeepOutA { seq, slot }),
                        _ => return Err(CanError::BadData),
                    }
                }
                op::GET_STATE => simple(PtuCommand::GetState)?,
                op::SET_TELEMETRY_RATE => {
                    let mut r = R::new(data, 5)?;
                    let seq = r.u16();
                    let _op = r.u8();
                    cmd(seq, PtuCommand::SetTelemetryRate { hz: r.u16() })
                }
                _ => unknown(frame),
            }
        }
        ACK => match data {
            [a, b] => reply(PtuReply::Ack {
                seq: u16::from_le_bytes([*a, *b]),
            }),
            [a, b, c] => reply(PtuReply::Nack {
                seq: u16::from_le_bytes([*a, *b]),
                code: NackCode::from_u8(*c),
            }),
            _ => return Err(CanError::BadLength),
        },
        STATE_A => {
            let mut r = R::new(data, 7)?;
            let time_us = r.u32();
            let flags = StateFlags(r.u16());
            Step::Start(Partial::StateA {
                time_us,
                flags,
                fault: FaultCode::from_u8(r.u8()),
            })
        }
        _ => unknown(frame),
    })
}

fn unknown(frame: &CanFrame) -> Step {
    let mut data = heapless::Vec::new();
    // `payload()` is at most 8 bytes, the Vec's capacity.
    let _ = data.extend_from_slice(frame.payload());
    Step::Done(CanMessage::Unknown {
        function: frame.function(),
        node: frame.node(),
        data,
    })
}

/// Joins a continuation frame to a node's partial sequence: the finished message, or the
/// partial to keep waiting with.
fn continue_with(p: Partial, frame: &CanFrame) -> Result<Result<CanMessage, Partial>, CanError> {
    use function::*;
    let node = frame.node();
    let data = frame.payload();
    let tagged = |seq: u16, len: usize| -> Result<R<'_>, CanError> {
        let mut r = R::new(data, len)?;
        if r.u8() != seq as u8 {
            return Err(CanError::UnexpectedFrame);
        }
        Ok(r)
    };
    let done = |seq, command| Ok(Ok(CanMessage::Command { node, seq, command }));
    match (p, frame.function()) {
        (Partial::MoveA { seq, target }, MOVE_B) => {
            let mut r = tagged(seq, 8)?;
            let max_vel = r.u24();
            let max_acc = r.u24();
            let sync = match r.u8() {
                0 => false,
                1 => true,
                _ => return Err(CanError::BadData),
            };
            done(
                seq,
                PtuCommand::MoveTo {
                    target,
                    max_vel,
                    max_acc,
                    sync,
                },
            )
        }
        (Partial::SweepA { seq, from }, SWEEP_B) => {
            let to = tagged(seq, 7)?.pan_tilt24();
            Ok(Err(Partial::SweepB { seq, from, to }))
        }
        (Partial::SweepB { seq, from, to }, SWEEP_C) => {
            // Five bytes: a `Sweep`; six, the last a 1: a `QueueSweep`.
            let queued = data.len() == 6;
            let mut r = tagged(seq, if queued { 6 } else { 5 })?;
            let velocity = r.u32();
            if !queued {
                return done(seq, PtuCommand::Sweep { from, to, velocity });
            }
            match r.u8() {
                SWEEP_QUEUED => done(seq, PtuCommand::QueueSweep { from, to, velocity }),
                _ => Err(CanError::BadData),
            }
        }
        (Partial::LimitsA { seq, min }, LIMITS_B) => {
            let max = tagged(seq, 7)?.pan_tilt24();
            Ok(Err(Partial::LimitsB { seq, min, max }))
        }
        (Partial::KeepOutA { seq, slot }, LIMITS_B) => {
            let min = tagged(seq, 7)?.pan_tilt24();
            Ok(Err(Partial::KeepOutB { seq, slot, min }))
        }
        (Partial::KeepOutB { seq, slot, min }, LIMITS_B) => {
            let max = tagged(seq, 7)?.pan_tilt24();
            done(
                seq,
                PtuCommand::SetKeepOut {
                    slot,
                    area: Some(KeepOut { min, max }),
                },
            )
        }
        (Partial::LimitsB { seq, min, max }, LIMITS_C) => {
            let mut r = tagged(seq, 7)?;
            let max_vel = r.u24();
            let max_acc = r.u24();
            done(
                seq,
                PtuCommand::SetLimits(Limits {
                    min,
                    max,
                    max_vel,
                    max_acc,
                }),
            )
        }
        (
            Partial::StateA {
                time_us,
                flags,
                fault,
            },
            STATE_B,
        ) => {
            let mut r = R::new(data, 8)?;
            let pan = r.i32();
            let position = PanTilt::new(pan, r.i32());
            Ok(Err(Partial::StateB {
                time_us,
                flags,
                fault,
                position,
            }))
        }
        (
            Partial::StateB {
                time_us,
                flags,
                fault,
                position,
            },
            STATE_C,
        ) => {
            let mut r = R::new(data, 8)?;
            let pan = r.i32();
            let velocity = PanTilt::new(pan, r.i32());
            let state = PtuState {
                time_us,
                position,
                velocity,
                flags,
                fault,
            };
            Ok(Ok(CanMessage::Reply {
                node,
                reply: PtuReply::State(state),
            }))
        }
        _ => Err(CanError::UnexpectedFrame),
    }
}
