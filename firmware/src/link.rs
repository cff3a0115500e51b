//! Link plumbing: the serial transmit ring, link identifiers and counters.

/// Which link a command came in on (its replies go back the same way).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// The serial byte stream (COBS frames).
    Serial,
    /// The CAN bus.
    Can,
    /// A direct call of [`crate::Controller::command`] (no reply is sent).
    Local,
}

/// Counters of the links, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Commands decoded and handled (both links).
    pub commands: u32,
    /// Serial frames dropped for a bad CRC, bad COBS, bad version, overflow or shortness.
    pub serial_dropped: u32,
    /// Serial frames that were intact but not a valid command (answered with `BadFrame`).
    pub serial_bad_payload: u32,
    /// CAN frames that could not be decoded.
    pub can_errors: u32,
    /// Outgoing serial frames dropped because the transmit ring was full.
    pub serial_tx_overruns: u32,
    /// Outgoing CAN frames refused by the CAN queue.
    pub can_tx_overruns: u32,
    /// Serial read or write errors reported by the port.
    pub serial_io_errors: u32,
    /// Intact serial frames refused because a key is provisioned and their signature is
    /// absent, forged or replayed (answered with `Unauthenticated`).
    pub serial_unauthenticated: u32,
    /// CAN commands refused because a key is provisioned and CAN cannot be signed (only
    /// stops and `GetState` pass).
    pub can_unauthenticated: u32,
    /// Serial replies and telemetry not sent because the store could not reserve signing
    /// counters for them (a keyed firmware never signs with a counter it cannot keep
    /// above after a reset).
    pub serial_tx_unreserved: u32,
}

/// Capacity of the serial transmit ring, bytes (about ten `State` frames).
pub const TX_RING: usize = 512;

/// A byte ring for outgoing serial frames, so a slow UART never blocks the control loop.
#[derive(Debug, Clone)]
pub struct TxRing {
    buf: [u8; TX_RING],
    head: usize,
    len: usize,
}

impl Default for TxRing {
    fn default() -> Self {
        Self::new()
    }
}

impl TxRing {
    /// An empty ring.
    pub const fn new() -> Self {
        Self {
            buf: [0; TX_RING],
            head: 0,
            len: 0,
        }
    }

    /// Bytes queued.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Queues all of `bytes`, or nothing if they do not fit (frames are never split).
    pub fn push_all(&mut self, bytes: &[u8]) -> bool {
        if bytes.len() > TX_RING.saturating_sub(self.len) {
            return false;
        }
        for &b in bytes {
            // head < TX_RING and len < TX_RING here, so neither sum can overflow.
            let idx = self.head.wrapping_add(self.len) % TX_RING;
            if let Some(slot) = self.buf.get_mut(idx) {
                *slot = b;
            }
            self.len = self.len.saturating_add(1);
        }
        true
    }

    /// The longest contiguous run of queued bytes from the front.
    pub fn front_chunk(&self) -> &[u8] {
        let end = self.head.saturating_add(self.len).min(TX_RING);
        self.buf.get(self.head..end).unwrap_or(&[])
    }

    /// Drops `n` bytes from the front (after they were written).
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.head = self.head.wrapping_add(n) % TX_RING;
        self.len = self.len.saturating_sub(n);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;

    #[test]
    fn ring_wraps_and_refuses_overflow() {
        let mut r = TxRing::new();
        assert!(r.push_all(&[1; 500]));
        assert!(!r.push_all(&[2; 20]));
        r.consume(490);
        assert!(r.push_all(&[3; 20]));
        assert_eq!(r.front_chunk().len(), 22);
        r.consume(22);
        assert_eq!(r.front_chunk(), &[3; 8][..]);
        r.consume(100);
        assert!(r.is_empty());
    }
}
