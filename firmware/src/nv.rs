//! State that must outlive a reset: the E-stop command latch, the link's replay floor and
//! the signing counter of the firmware's own frames.
//!
//! The controller keeps one small record in an [`NvStore`] (a flash sector pair, an EEPROM
//! page, a battery-backed backup domain or FRAM on a board; [`RamStore`] in tests and in
//! `hil-sim`, which keeps it across simulated resets; [`NoStore`] on boards without one).
//! The record is written when the E-stop latch changes (at once: a power cut right after
//! an `EStop` must not release the head), when the signed link's counter has advanced, at
//! most once per [`crate::Config::nv_persist_ms`] (flash wear), and when the firmware's own
//! signing counter nears the block it reserved (once per [`TX_BLOCK`]` / 2` frames), and
//! read once at start.
//!
//! # Layout
//!
//! ```text
//! region = slot0 ++ slot1                     (NV_LEN = 2 × RECORD_LEN bytes)
//! slot   = magic:u8 (0xA5) ++ version:u8 (2) ++ seq:u32 LE ++ flags:u8 ++ floor:u64 LE
//!          ++ boots:u32 LE ++ tx_reserved:u64 LE ++ crc:u32 LE ++ pad:u8
//! flags  = bit 0: E-stop command latched
//! crc    = CRC-32/ISO-HDLC over the bytes before it
//! ```
//!
//! `tx_reserved` is the highest counter the firmware may sign its replies and telemetry
//! with before it writes a new record: a signed firmware starts its counter there after a
//! reset, so it never signs two frames with one counter, without a write per frame.
//!
//! Records of the earlier layout (version 1: 24-byte slots at offsets 0 and 24, no
//! `tx_reserved`) are still read, so a firmware update keeps a latched E-stop.
//!
//! Writes alternate between the slots and the valid slot with the higher `seq` wins, so a
//! write torn by a reset leaves the previous record readable. On NOR flash the two slots
//! belong in separately erasable units. A region never written (or a [`NoStore`]) reads as
//! the defaults: unlatched, floor 0. A store that cannot be *read* starts latched: the
//! firmware cannot tell that the operator's E-stop was cleared, so it fails safe.
//!
//! # Panics
//!
//! Nothing here panics on any stored bytes.

use apache_protocol::frame::FRAME_CRC;

/// Bytes of one record slot.
pub const RECORD_LEN: usize = 32;
/// Bytes of one slot of the version-1 layout (read at start, never written).
const V1_RECORD_LEN: usize = 24;
/// Bytes of the region the controller uses in its [`NvStore`], from offset 0.
pub const NV_LEN: usize = 2 * RECORD_LEN;

const MAGIC: u8 = 0xA5;
const VERSION: u8 = 2;
const V1: u8 = 1;
const FLAG_ESTOP: u8 = 1;

/// Counters the firmware reserves for its own signed frames per record write: at 100 Hz
/// telemetry and its replies, one write every few minutes.
pub const TX_BLOCK: u64 = 1 << 16;

/// A small non-volatile region of at least [`NV_LEN`] bytes (offsets from 0).
///
/// `write` must have stored the bytes when it returns `Ok` (a board whose flash program
/// takes longer than a control period keeps this state in backup SRAM or FRAM instead).
pub trait NvStore {
    /// What a failed access reports.
    type Error: core::fmt::Debug;
    /// Reads `buf.len()` bytes at `offset`.
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), Self::Error>;
    /// Writes `data` at `offset` (erasing first if the medium needs it).
    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), Self::Error>;
}

/// No non-volatile memory: reads as never written, writes are dropped. The E-stop command
/// latch and the replay floor then end at a reset.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct NoStore;

impl NvStore for NoStore {
    type Error = core::convert::Infallible;
    fn read(&mut self, _offset: usize, buf: &mut [u8]) -> Result<(), Self::Error> {
        buf.fill(0xFF);
        Ok(())
    }
    fn write(&mut self, _offset: usize, _data: &[u8]) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// An access outside a [`RamStore`], or one made while it is set to fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RamStoreError;

/// A region in RAM (erased: 0xFF), for tests and simulations: kept as long as the value
/// is, e.g. across a simulated reset that rebuilds the controller around it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RamStore {
    /// The stored bytes.
    pub bytes: [u8; NV_LEN],
    /// Writes done.
    pub writes: u32,
    /// Fail every access (a broken part).
    pub failing: bool,
}

impl Default for RamStore {
    fn default() -> Self {
        Self {
            bytes: [0xFF; NV_LEN],
            writes: 0,
            failing: false,
        }
    }
}

impl NvStore for RamStore {
    type Error = RamStoreError;
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), RamStoreError> {
        let end = offset.checked_add(buf.len()).ok_or(RamStoreError)?;
        match self.bytes.get(offset..end) {
            Some(src) if !self.failing => {
                buf.copy_from_slice(src);
                Ok(())
            }
            _ => Err(RamStoreError),
        }
    }
    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), RamStoreError> {
        let end = offset.checked_add(data.len()).ok_or(RamStoreError)?;
        match self.bytes.get_mut(offset..end) {
            Some(dst) if !self.failing => {
                dst.copy_from_slice(data);
                self.writes = self.writes.saturating_add(1);
                Ok(())
            }
            _ => Err(RamStoreError),
        }
    }
}

/// The persisted state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NvState {
    /// The E-stop command latch (cleared only by `ClearEStop`).
    pub estop: bool,
    /// The signed link's last accepted counter: frames at or below it are replays.
    pub floor: u64,
    /// Starts since the record was first written.
    pub boots: u32,
    /// The highest counter the firmware may sign its own frames with (0 = none reserved).
    pub tx_reserved: u64,
}

impl NvState {
    fn encode(&self, seq: u32) -> [u8; RECORD_LEN] {
        let mut out = [0u8; RECORD_LEN];
        let flags = if self.estop { FLAG_ESTOP } else { 0 };
        let mut w = Cursor(&mut out, 0);
        w.put(&[MAGIC, VERSION]);
        w.put(&seq.to_le_bytes());
        w.put(&[flags]);
        w.put(&self.floor.to_le_bytes());
        w.put(&self.boots.to_le_bytes());
        w.put(&self.tx_reserved.to_le_bytes());
        let crc_at = w.1;
        let crc = FRAME_CRC.checksum(w.0.get(..crc_at).unwrap_or(&[]));
        w.put(&crc.to_le_bytes());
        out
    }

    /// The record in `slot` (a slot of the current layout, or of version 1) and its
    /// sequence number, if it is intact.
    fn decode(slot: &[u8]) -> Option<(u32, NvState)> {
        // magic, version, seq, flags, floor, boots (+ tx_reserved), then the CRC.
        let (version, body_len) = match slot.get(1) {
            Some(&VERSION) => (VERSION, RECORD_LEN - 5),
            Some(&V1) => (V1, V1_RECORD_LEN - 5),
            _ => return None,
        };
        let body = slot.get(..body_len)?;
        let crc = u32::from_le_bytes(
            slot.get(body_len..body_len.saturating_add(4))?
                .try_into()
                .ok()?,
        );
        if FRAME_CRC.checksum(body) != crc {
            return None;
        }
        let (&[magic, _], body) = body.split_first_chunk::<2>()?;
        if magic != MAGIC {
            return None;
        }
        let (seq, body) = body.split_first_chunk::<4>()?;
        let (&[flags], body) = body.split_first_chunk::<1>()?;
        let (floor, body) = body.split_first_chunk::<8>()?;
        let (boots, body) = body.split_first_chunk::<4>()?;
        let tx_reserved = if version == VERSION {
            u64::from_le_bytes(*body.split_first_chunk::<8>()?.0)
        } else {
            0
        };
        Some((
            u32::from_le_bytes(*seq),
            NvState {
                estop: flags & FLAG_ESTOP != 0,
                floor: u64::from_le_bytes(*floor),
                boots: u32::from_le_bytes(*boots),
                tx_reserved,
            },
        ))
    }
}

/// Writes byte slices one after another into a buffer, ignoring what does not fit (the
/// record's layout is fixed and fits by construction).
struct Cursor<'a>(&'a mut [u8; RECORD_LEN], usize);

impl Cursor<'_> {
    fn put(&mut self, bytes: &[u8]) {
        for b in bytes {
            if let Some(slot) = self.0.get_mut(self.1) {
                *slot = *b;
            }
            self.1 = self.1.saturating_add(1);
        }
    }
}

/// The controller's view of its store: the state, and where the next record goes.
#[derive(Debug, Clone)]
pub(crate) struct Nv<S> {
    store: S,
    /// The state last written (or read at start).
    pub(crate) saved: NvState,
    /// Sequence number of the last record.
    seq: u32,
    /// Slot of the last record.
    slot: usize,
    /// Failed reads and writes.
    pub(crate) errors: u32,
}

/// The intact record with the newest sequence number among `slots`, with its slot index.
///
/// Only records of `version` count: a version-1 record read through a slot of the current
/// layout is a leftover, not a record.
fn newest_of<'a>(
    slots: impl Iterator<Item = &'a [u8]>,
    version: u8,
) -> Option<(u32, usize, NvState)> {
    slots
        .enumerate()
        .filter(|(_, s)| s.get(1) == Some(&version))
        .filter_map(|(i, s)| NvState::decode(s).map(|(seq, st)| (seq, i, st)))
        // Sequence numbers compare by wrapping distance, so 0 follows u32::MAX.
        .reduce(|a, b| {
            if b.0.wrapping_sub(a.0) as i32 > 0 {
                b
            } else {
                a
            }
        })
}

impl<S: NvStore> Nv<S> {
    /// Reads the newest intact record (see the module docs for what a failed read means)
    /// and writes it back with one more boot, so the record exists from the first start;
    /// with `reserve_tx` that write also reserves the next [`TX_BLOCK`] signing counters.
    /// Returns the store and the state as read.
    pub(crate) fn open(mut store: S, reserve_tx: bool) -> (Self, NvState) {
        let mut slots = [[0u8; RECORD_LEN]; 2];
        let mut errors = 0u32;
        let mut unreadable = false;
        for (i, s) in slots.iter_mut().enumerate() {
            if store.read(i.saturating_mul(RECORD_LEN), s).is_err() {
                errors = errors.saturating_add(1);
                unreadable = true;
            }
        }
        let mut newest = newest_of(slots.iter().map(|s| s.as_slice()), VERSION);
        if newest.is_none() && !unreadable {
            // Written by a firmware of the version-1 layout: its slots sit at 0 and 24.
            let mut old = [0u8; 2 * V1_RECORD_LEN];
            if store.read(0, &mut old).is_ok() {
                // The next write goes to the other slot: after an old slot 0 that is the
                // new slot 1 (32..64), which leaves the old record intact until it is done.
                newest = newest_of(old.chunks_exact(V1_RECORD_LEN), V1);
            }
        }
        let (seq, slot, mut saved) = newest.unwrap_or((0, 1, NvState::default()));
        if unreadable && newest.is_none() {
            saved.estop = true;
        }
        let mut nv = Self {
            store,
            saved,
            seq,
            slot,
            errors,
        };
        let reserve = if reserve_tx { TX_BLOCK } else { 0 };
        let next = NvState {
            boots: saved.boots.saturating_add(1),
            tx_reserved: saved.tx_reserved.saturating_add(reserve),
            ..saved
        };
        nv.save(next);
        (nv, saved)
    }

    /// Writes `state` into the other slot; a failure is counted and `saved` keeps what
    /// the store holds.
    pub(crate) fn save(&mut self, state: NvState) {
        let seq = self.seq.wrapping_add(1);
        let slot = 1usize.saturating_sub(self.slot);
        let bytes = state.encode(seq);
        match self.store.write(slot.saturating_mul(RECORD_LEN), &bytes) {
            Ok(()) => {
                self.seq = seq;
                self.slot = slot;
                self.saved = state;
            }
            Err(_) => self.errors = self.errors.saturating_add(1),
        }
    }

    /// The store, for diagnostics.
    pub(crate) fn store(&self) -> &S {
        &self.store
    }

    /// Gives the store back.
    pub(crate) fn into_store(self) -> S {
        self.store
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_the_newest_intact_one_wins() {
        let (mut nv, _) = Nv::open(RamStore::default(), false);
        assert_eq!(
            nv.saved,
            NvState {
                boots: 1,
                ..NvState::default()
            }
        );
        nv.save(NvState {
            estop: true,
            floor: 0x0102_0304_0506_0708,
            boots: 1,
            tx_reserved: 0x1112_1314_1516_1718,
        });
        let bytes = nv.into_store().bytes;
        let (nv, _) = Nv::open(
            RamStore {
                bytes,
                ..RamStore::default()
            },
            false,
        );
        assert_eq!(
            nv.saved,
            NvState {
                estop: true,
                floor: 0x0102_0304_0506_0708,
                boots: 2,
                tx_reserved: 0x1112_1314_1516_1718,
            }
        );
        // Every single-byte corruption of the newest record falls back to an older one
        // (never to garbage, never to a panic).
        let store = nv.into_store();
        let newest = (0..2)
            .max_by_key(|i| {
                let s: [u8; RECORD_LEN] = store.bytes[i * RECORD_LEN..][..RECORD_LEN]
                    .try_into()
                    .unwrap();
                NvState::decode(&s).map(|(seq, _)| seq)
            })
            .unwrap();
        for i in 0..RECORD_LEN - 1 {
            let mut bytes = store.bytes;
            bytes[newest * RECORD_LEN + i] ^= 0x40;
            let (nv, _) = Nv::open(
                RamStore {
                    bytes,
                    ..RamStore::default()
                },
                false,
            );
            assert!(nv.saved.estop, "byte {i}");
            assert_eq!(nv.saved.floor, 0x0102_0304_0506_0708, "byte {i}");
            assert_eq!(nv.saved.tx_reserved, 0x1112_1314_1516_1718, "byte {i}");
        }
    }

    /// A version-1 record (24 bytes, no reserved counter) as the earlier firmware wrote it.
    fn v1_record(seq: u32, estop: bool, floor: u64) -> [u8; V1_RECORD_LEN] {
        let mut out = [0u8; V1_RECORD_LEN];
        out[0] = MAGIC;
        out[1] = V1;
        out[2..6].copy_from_slice(&seq.to_le_bytes());
        out[6] = u8::from(estop);
        out[7..15].copy_from_slice(&floor.to_le_bytes());
        out[15..19].copy_from_slice(&3u32.to_le_bytes());
        let crc = FRAME_CRC.checksum(&out[..19]);
        out[19..23].copy_from_slice(&crc.to_le_bytes());
        out
    }

    #[test]
    fn a_record_of_the_earlier_layout_keeps_its_latch_and_floor() {
        for newest_slot in 0..2 {
            let mut bytes = [0xFF; NV_LEN];
            let seqs = if newest_slot == 0 { [8, 7] } else { [7, 8] };
            for (i, seq) in seqs.into_iter().enumerate() {
                let latched = seq == 8;
                let rec = v1_record(seq, latched, u64::from(seq) * 100);
                bytes[i * V1_RECORD_LEN..][..V1_RECORD_LEN].copy_from_slice(&rec);
            }
            let (nv, _) = Nv::open(
                RamStore {
                    bytes,
                    ..RamStore::default()
                },
                false,
            );
            assert!(nv.saved.estop, "newest in slot {newest_slot}");
            assert_eq!(nv.saved.floor, 800);
            assert_eq!(nv.saved.boots, 4);
            assert_eq!(nv.saved.tx_reserved, 0);
            // Written back in the current layout: it reads the same from now on.
            let (again, _) = Nv::open(nv.into_store(), false);
            assert!(again.saved.estop);
            assert_eq!(again.saved.floor, 800);
            assert_eq!(again.saved.boots, 5);
        }
    }

    #[test]
    fn a_blank_store_starts_clear_and_an_unreadable_one_latched() {
        assert!(!Nv::open(NoStore, false).0.saved.estop);
        let (nv, _) = Nv::open(
            RamStore {
                failing: true,
                ..RamStore::default()
            },
            true,
        );
        assert!(nv.saved.estop);
        assert_eq!(nv.errors, 3);
    }
}
