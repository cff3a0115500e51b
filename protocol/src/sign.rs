//! Message authentication for the serial links, in the spirit of MAVLink v2 signing.
//!
//! Anyone who can write to a serial port can otherwise command motion, and a captured frame
//! can be replayed. With a shared secret [`Key`] configured on both ends, every frame carries
//! a [`Signature`]:
//!
//! ```text
//! signature = link_id:u8 ++ counter:u64 LE ++ tag:[u8; 8]
//! tag       = HMAC-SHA256(key, link_id ++ counter LE ++ message)[..8]
//! ```
//!
//! `message` is whatever the framing protects (for the frame layer: version, sequence number
//! and payload). `link_id` names the sender (each planner, the daemon, the PTU), so that two
//! senders sharing a key do not refuse each other's counters. `counter` never repeats for a
//! key and link: a [`Signer`] seeds it from its clock (microseconds since the Unix epoch) and
//! increments it per frame, so a restarted sender continues above its last value, as
//! MAVLink's timestamp does.
//!
//! A [`Verifier`] accepts a frame only when the tag matches and the counter is newer than the
//! last one it accepted from that link (and than a floor given at start, so a frame captured
//! before a restart is refused too). The tag is checked first, in constant time, so a forger
//! cannot move a link's counter. Every refusal is counted ([`VerifyStats`]).
//!
//! # Panics
//!
//! Nothing in this module panics on any input; nothing allocates.
//!
//! ```
//! use apache_protocol::sign::{Key, Signer, Verifier, SignError};
//!
//! let key = Key::new([7; 32]);
//! let mut signer = Signer::new(key.clone(), 3, 1_000);
//! let mut verifier: Verifier<4> = Verifier::new(key, 0);
//! let sig = signer.sign(b"goto 5 5");
//! assert_eq!(verifier.verify(b"goto 5 5", Some(&sig)), Ok(()));
//! // The same frame again is a replay.
//! assert!(matches!(verifier.verify(b"goto 5 5", Some(&sig)), Err(SignError::Stale { .. })));
//! ```

use core::fmt;

use hmac::{KeyInit, Mac};

type HmacSha256 = hmac::Hmac<sha2::Sha256>;

/// Bytes of a key.
pub const KEY_LEN: usize = 32;

/// Bytes of the truncated HMAC tag (2⁻⁶⁴ forgery chance per try).
pub const TAG_LEN: usize = 8;

/// Bytes of a signature on the wire: link id, counter, tag.
pub const SIGNATURE_LEN: usize = 1 + 8 + TAG_LEN;

/// A shared secret of [`KEY_LEN`] bytes. `Debug` does not print it.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; KEY_LEN]);

impl Key {
    /// A key from its bytes.
    pub const fn new(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// A key from 64 hexadecimal digits (the key-file format); surrounding ASCII whitespace
    /// is ignored.
    pub fn from_hex(text: &str) -> Result<Self, SignError> {
        let text = text.trim_ascii();
        let digits = text.as_bytes();
        if digits.len() != 2 * KEY_LEN {
            return Err(SignError::BadKey);
        }
        let mut out = [0u8; KEY_LEN];
        for (byte, pair) in out.iter_mut().zip(digits.chunks_exact(2)) {
            let (Some(hi), Some(lo)) = (
                pair.first().and_then(|d| hex_value(*d)),
                pair.get(1).and_then(|d| hex_value(*d)),
            ) else {
                return Err(SignError::BadKey);
            };
            *byte = (hi << 4) | lo;
        }
        Ok(Self(out))
    }

    /// The key's bytes.
    pub fn as_bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }
}

impl fmt::Debug for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Key(<redacted>)")
    }
}

// Each arm's range guarantees the subtraction cannot wrap.
#[allow(clippy::arithmetic_side_effects)]
fn hex_value(d: u8) -> Option<u8> {
    match d {
        // The ranges make every subtraction and addition exact.
        b'0'..=b'9' => Some(d.wrapping_sub(b'0')),
        b'a'..=b'f' => Some(d.wrapping_sub(b'a').wrapping_add(10)),
        b'A'..=b'F' => Some(d.wrapping_sub(b'A').wrapping_add(10)),
        _ => None,
    }
}

/// The signature a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Signature {
    /// The sender.
    pub link_id: u8,
    /// Strictly increasing per key and link.
    pub counter: u64,
    /// The truncated HMAC-SHA256.
    pub tag: [u8; TAG_LEN],
}

impl Signature {
    /// The wire form: link id, counter (little-endian), tag.
    pub fn to_bytes(&self) -> [u8; SIGNATURE_LEN] {
        let mut out = [0u8; SIGNATURE_LEN];
        let (id, rest) = out.split_at_mut(1);
        let (counter, tag) = rest.split_at_mut(8);
        id.copy_from_slice(&[self.link_id]);
        counter.copy_from_slice(&self.counter.to_le_bytes());
        tag.copy_from_slice(&self.tag);
        out
    }

    /// Parses the wire form; `None` unless `bytes` is exactly [`SIGNATURE_LEN`] long.
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        let bytes: &[u8; SIGNATURE_LEN] = bytes.try_into().ok()?;
        let (id, rest) = bytes.split_first()?;
        let (counter, tag) = rest.split_at(8);
        Some(Self {
            link_id: *id,
            counter: u64::from_le_bytes(counter.try_into().ok()?),
            tag: tag.try_into().ok()?,
        })
    }
}

/// Why a signature was refused, or a key not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum SignError {
    /// A key is configured and the frame carries no signature.
    Unsigned,
    /// The tag does not match the message (forged, damaged, or another key).
    BadTag,
    /// The counter is not newer than the last accepted from that link (a replay).
    Stale {
        /// The sender.
        link_id: u8,
        /// The last counter accepted from it (or the floor).
        last: u64,
        /// The counter of the refused frame.
        got: u64,
    },
    /// More distinct senders than the verifier tracks.
    TooManyLinks,
    /// A link id this verifier does not accept (e.g. its own: a reflected frame).
    WrongLink(u8),
    /// A key that is not 64 hexadecimal digits.
    BadKey,
}

impl fmt::Display for SignError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SignError::Unsigned => f.write_str("unsigned frame on a signed link"),
            SignError::BadTag => f.write_str("bad signature"),
            SignError::Stale { link_id, last, got } => write!(
                f,
                "stale counter {got} from link {link_id} (last accepted {last}): replay"
            ),
            SignError::TooManyLinks => f.write_str("too many signing links"),
            SignError::WrongLink(id) => {
                write!(f, "frames signed as link {id} are not accepted here")
            }
            SignError::BadKey => f.write_str("a key is 64 hexadecimal digits"),
        }
    }
}

impl core::error::Error for SignError {}

/// The tag of `message` sent on `link_id` with `counter`.
pub fn compute_tag(key: &Key, link_id: u8, counter: u64, message: &[u8]) -> [u8; TAG_LEN] {
    let mac = keyed(key, link_id, counter, message);
    let full = mac.finalize().into_bytes();
    let mut tag = [0u8; TAG_LEN];
    for (t, b) in tag.iter_mut().zip(full.iter()) {
        *t = *b;
    }
    tag
}

fn keyed(key: &Key, link_id: u8, counter: u64, message: &[u8]) -> HmacSha256 {
    // HMAC takes keys of any length, so this cannot fail for a 32-byte key.
    let mut mac = match HmacSha256::new_from_slice(key.as_bytes()) {
        Ok(m) => m,
        Err(_) => HmacSha256::new(&Default::default()),
    };
    mac.update(&[link_id]);
    mac.update(&counter.to_le_bytes());
    mac.update(message);
    mac
}

/// Signs outgoing frames of one link.
#[derive(Debug, Clone)]
pub struct Signer {
    key: Key,
    link_id: u8,
    counter: u64,
}

impl Signer {
    /// A signer for `link_id` whose first counter is `start + 1`; seed `start` from the
    /// clock (µs since the Unix epoch) so a restarted sender stays above its old counters.
    pub fn new(key: Key, link_id: u8, start: u64) -> Self {
        Self {
            key,
            link_id,
            counter: start,
        }
    }

    /// The link id this signer signs as.
    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    /// The counter of the last signature made (the start value before the first one); the
    /// next signature carries this plus one.
    pub fn counter(&self) -> u64 {
        self.counter
    }

    /// Raises the counter to at least `now` (a sender whose clock moved on between frames
    /// keeps counters tied to time, which a verifier's floor relies on after a restart).
    pub fn advance_to(&mut self, now: u64) {
        self.counter = self.counter.max(now);
    }

    /// Signs `message` with the next counter. At `u64::MAX` the counter stays there, and a
    /// verifier then refuses every further frame rather than accept a repeat.
    pub fn sign(&mut self, message: &[u8]) -> Signature {
        let mut t = self.begin();
        t.update(message);
        t.finish()
    }

    /// Starts signing a message that arrives in pieces (the framing streams it), with the
    /// next counter; see [`Signer::sign`].
    pub fn begin(&mut self) -> Tagger {
        self.counter = self.counter.saturating_add(1);
        Tagger {
            mac: keyed(&self.key, self.link_id, self.counter, &[]),
            link_id: self.link_id,
            counter: self.counter,
        }
    }
}

/// A signature being computed over a message fed in pieces ([`Signer::begin`]).
#[derive(Clone)]
pub struct Tagger {
    mac: HmacSha256,
    link_id: u8,
    counter: u64,
}

impl fmt::Debug for Tagger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tagger")
            .field("link_id", &self.link_id)
            .field("counter", &self.counter)
            .finish_non_exhaustive()
    }
}

impl Tagger {
    /// Feeds the next bytes of the message.
    pub fn update(&mut self, bytes: &[u8]) {
        self.mac.update(bytes);
    }

    /// The signature of everything fed.
    pub fn finish(self) -> Signature {
        let full = self.mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        for (t, b) in tag.iter_mut().zip(full.iter()) {
            *t = *b;
        }
        Signature {
            link_id: self.link_id,
            counter: self.counter,
            tag,
        }
    }
}

/// What a [`Verifier`] accepted and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct VerifyStats {
    /// Frames accepted.
    pub accepted: u32,
    /// Frames refused for carrying no signature.
    pub unsigned: u32,
    /// Frames refused for a bad tag.
    pub bad_tag: u32,
    /// Frames refused as replays (counter not newer).
    pub stale: u32,
    /// Frames refused because the link table was full.
    pub too_many_links: u32,
    /// Frames refused for a link id this verifier does not accept.
    pub wrong_link: u32,
}

impl VerifyStats {
    /// Every refusal.
    pub fn refused(&self) -> u32 {
        self.unsigned
            .saturating_add(self.bad_tag)
            .saturating_add(self.stale)
            .saturating_add(self.too_many_links)
            .saturating_add(self.wrong_link)
    }
}

/// Which link ids a [`Verifier`] accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LinkFilter {
    Any,
    Only(u8),
    Except(u8),
}

/// Checks incoming frames: tag first, then the counter against the last accepted from the
/// same link. Tracks up to `LINKS` senders.
#[derive(Debug, Clone)]
pub struct Verifier<const LINKS: usize> {
    key: Key,
    floor: u64,
    filter: LinkFilter,
    last: heapless::Vec<(u8, u64), LINKS>,
    stats: VerifyStats,
}

impl<const LINKS: usize> Verifier<LINKS> {
    /// A verifier that refuses counters at or below `floor` from every link (the time of the
    /// last start minus the clock tolerance, or a persisted last counter).
    pub fn new(key: Key, floor: u64) -> Self {
        Self {
            key,
            floor,
            filter: LinkFilter::Any,
            last: heapless::Vec::new(),
            stats: VerifyStats::default(),
        }
    }

    /// This verifier accepts frames signed as `link_id` only (a planner accepts the daemon's).
    pub fn only_from(mut self, link_id: u8) -> Self {
        self.filter = LinkFilter::Only(link_id);
        self
    }

    /// This verifier refuses frames signed as `link_id` (a sender's own id: a frame it sent,
    /// reflected back at it, must not pass as the other side's).
    pub fn except_from(mut self, link_id: u8) -> Self {
        self.filter = LinkFilter::Except(link_id);
        self
    }

    /// Starts `link_id` at `counter` (a last counter persisted before a restart): its frames
    /// must be newer. Never lowers a counter; fails only when the link table is full.
    pub fn remember(&mut self, link_id: u8, counter: u64) -> Result<(), SignError> {
        let counter = counter.max(self.floor);
        match self.last.iter_mut().find(|(id, _)| *id == link_id) {
            Some((_, last)) => *last = (*last).max(counter),
            None => self
                .last
                .push((link_id, counter))
                .map_err(|_| SignError::TooManyLinks)?,
        }
        Ok(())
    }

    /// Every link seen (or remembered) with its last accepted counter.
    pub fn links(&self) -> impl Iterator<Item = (u8, u64)> + '_ {
        self.last.iter().copied()
    }

    /// Accepts `message` with `signature`, or says why not. An accepted counter becomes the
    /// link's new last counter.
    pub fn verify(
        &mut self,
        message: &[u8],
        signature: Option<&Signature>,
    ) -> Result<(), SignError> {
        self.verify_parts(&[message], signature)
    }

    /// [`Verifier::verify`] of a message given in pieces (concatenated in order).
    pub fn verify_parts(
        &mut self,
        parts: &[&[u8]],
        signature: Option<&Signature>,
    ) -> Result<(), SignError> {
        let result = self.check(parts, signature);
        let s = &mut self.stats;
        let slot = match result {
            Ok(()) => &mut s.accepted,
            Err(SignError::Unsigned) => &mut s.unsigned,
            Err(SignError::BadTag) => &mut s.bad_tag,
            Err(SignError::Stale { .. }) => &mut s.stale,
            Err(SignError::WrongLink(_)) => &mut s.wrong_link,
            Err(SignError::TooManyLinks | SignError::BadKey) => &mut s.too_many_links,
        };
        *slot = slot.saturating_add(1);
        result
    }

    fn check(&mut self, parts: &[&[u8]], signature: Option<&Signature>) -> Result<(), SignError> {
        let sig = signature.ok_or(SignError::Unsigned)?;
        let mut mac = keyed(&self.key, sig.link_id, sig.counter, &[]);
        for p in parts {
            mac.update(p);
        }
        mac.verify_truncated_left(&sig.tag)
            .map_err(|_| SignError::BadTag)?;
        let refused = match self.filter {
            LinkFilter::Any => false,
            LinkFilter::Only(id) => sig.link_id != id,
            LinkFilter::Except(id) => sig.link_id == id,
        };
        if refused {
            return Err(SignError::WrongLink(sig.link_id));
        }
        let floor = self.floor;
        match self.last.iter_mut().find(|(id, _)| *id == sig.link_id) {
            Some((_, last)) => {
                if sig.counter <= *last {
                    return Err(SignError::Stale {
                        link_id: sig.link_id,
                        last: *last,
                        got: sig.counter,
                    });
                }
                *last = sig.counter;
            }
            None => {
                if sig.counter <= floor {
                    return Err(SignError::Stale {
                        link_id: sig.link_id,
                        last: floor,
                        got: sig.counter,
                    });
                }
                self.last
                    .push((sig.link_id, sig.counter))
                    .map_err(|_| SignError::TooManyLinks)?;
            }
        }
        Ok(())
    }

    /// The last counter accepted from `link_id`.
    pub fn last_counter(&self, link_id: u8) -> Option<u64> {
        self.last
            .iter()
            .find(|(id, _)| *id == link_id)
            .map(|(_, c)| *c)
    }

    /// The highest counter accepted from any link, or the floor (to persist across a
    /// restart).
    pub fn high_water(&self) -> u64 {
        self.last.iter().map(|(_, c)| *c).fold(self.floor, u64::max)
    }

    /// Counts of accepted and refused frames.
    pub fn stats(&self) -> VerifyStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::format;

    /// RFC 4231 test case 2 (key "Jefe"), through the same HMAC the tags use: the first 8
    /// bytes of HMAC-SHA256("Jefe", "what do ya want for nothing?").
    #[test]
    fn hmac_matches_rfc_4231() {
        let mut mac = HmacSha256::new_from_slice(b"Jefe").unwrap();
        mac.update(b"what do ya want for nothing?");
        let full = mac.finalize().into_bytes();
        assert_eq!(
            full[..TAG_LEN],
            [0x5b, 0xdc, 0xc1, 0x46, 0xbf, 0x60, 0x75, 0x4e]
        );
    }

    #[test]
    fn tag_covers_link_counter_and_message() {
        let k = Key::new([1; KEY_LEN]);
        let t = compute_tag(&k, 1, 5, b"abc");
        assert_ne!(t, compute_tag(&k, 2, 5, b"abc"));
        assert_ne!(t, compute_tag(&k, 1, 6, b"abc"));
        assert_ne!(t, compute_tag(&k, 1, 5, b"abd"));
        assert_ne!(t, compute_tag(&Key::new([2; KEY_LEN]), 1, 5, b"abc"));
        assert_eq!(t, compute_tag(&k, 1, 5, b"abc"));
    }

    #[test]
    fn forged_replayed_unsigned_and_old_frames_are_refused_and_counted() {
        let key = Key::new([9; KEY_LEN]);
        let mut a = Signer::new(key.clone(), 1, 100);
        let mut b = Signer::new(key.clone(), 2, 50);
        let mut v: Verifier<2> = Verifier::new(key, 60);
        let s1 = a.sign(b"m1");
        assert_eq!(v.verify(b"m1", Some(&s1)), Ok(()));
        assert!(matches!(
            v.verify(b"m1", Some(&s1)),
            Err(SignError::Stale { .. })
        ));
        // Another message under a valid header: the tag does not match.
        assert_eq!(v.verify(b"m2", Some(&s1)), Err(SignError::BadTag));
        // A forged counter far ahead must not move the link's counter.
        let mut forged = a.sign(b"m3");
        forged.counter += 1000;
        assert_eq!(v.verify(b"m3", Some(&forged)), Err(SignError::BadTag));
        assert_eq!(v.last_counter(1), Some(101));
        assert_eq!(v.verify(b"m4", None), Err(SignError::Unsigned));
        // Link 2's counters (51..) are below the floor: frames from before a restart.
        let old = b.sign(b"x");
        assert!(matches!(
            v.verify(b"x", Some(&old)),
            Err(SignError::Stale { last: 60, .. })
        ));
        b.advance_to(200);
        assert_eq!(v.verify(b"y", Some(&b.sign(b"y"))), Ok(()));
        let mut c = Signer::new(Key::new([9; KEY_LEN]), 3, 500);
        assert_eq!(
            v.verify(b"z", Some(&c.sign(b"z"))),
            Err(SignError::TooManyLinks)
        );
        let st = v.stats();
        assert_eq!(
            (st.accepted, st.stale, st.bad_tag, st.unsigned),
            (2, 2, 2, 1)
        );
        assert_eq!(st.too_many_links, 1);
        assert_eq!(st.refused(), 6);
        assert_eq!(v.high_water(), 201);
    }

    #[test]
    fn link_filters_and_remembered_counters() {
        let key = Key::new([4; KEY_LEN]);
        let mut daemon = Signer::new(key.clone(), 0, 1_000);
        let mut planner = Signer::new(key.clone(), 1, 1_000);
        // A daemon refuses its own frames reflected back; a planner accepts only the daemon's.
        let mut at_daemon: Verifier<4> = Verifier::new(key.clone(), 0).except_from(0);
        let mut at_planner: Verifier<4> = Verifier::new(key.clone(), 0).only_from(0);
        let d = daemon.sign(b"resp");
        let p = planner.sign(b"req");
        assert_eq!(
            at_daemon.verify(b"resp", Some(&d)),
            Err(SignError::WrongLink(0))
        );
        assert_eq!(at_daemon.verify(b"req", Some(&p)), Ok(()));
        assert_eq!(
            at_planner.verify(b"req", Some(&p)),
            Err(SignError::WrongLink(1))
        );
        assert_eq!(at_planner.verify(b"resp", Some(&d)), Ok(()));
        assert_eq!(at_daemon.stats().wrong_link, 1);
        // A persisted counter outlives a restart: the old frame is refused, a newer accepted.
        let mut restarted: Verifier<4> = Verifier::new(key, 0).except_from(0);
        restarted.remember(1, 1_001).unwrap();
        restarted.remember(1, 5).unwrap();
        assert_eq!(restarted.last_counter(1), Some(1_001));
        assert!(matches!(
            restarted.verify(b"req", Some(&p)),
            Err(SignError::Stale { .. })
        ));
        assert_eq!(
            restarted.verify(b"new", Some(&planner.sign(b"new"))),
            Ok(())
        );
        let links: std::vec::Vec<_> = restarted.links().collect();
        assert_eq!(links, [(1, 1_002)]);
    }

    #[test]
    fn signature_and_key_wire_forms() {
        let s = Signature {
            link_id: 4,
            counter: 0x0102_0304_0506_0708,
            tag: [1, 2, 3, 4, 5, 6, 7, 8],
        };
        let b = s.to_bytes();
        assert_eq!(b[..9], [4, 8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(Signature::from_bytes(&b), Some(s));
        assert_eq!(Signature::from_bytes(&b[..16]), None);
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n";
        let k = Key::from_hex(hex).unwrap();
        assert_eq!(k.as_bytes()[..3], [0x00, 0x11, 0x22]);
        assert_eq!(k.as_bytes()[31], 0xff);
        for bad in [
            "",
            "00",
            &hex[..63],
            "zz112233445566778899aabbccddeeff00112233445566778899aabbccddeeff",
        ] {
            assert_eq!(Key::from_hex(bad), Err(SignError::BadKey), "{bad:?}");
        }
        assert_eq!(format!("{k:?}"), "Key(<redacted>)");
    }
}
