//! Fuzzes the COBS/CRC frame decoder: any byte stream, in any chunking, must not panic, and
//! every message it yields must re-encode (unsigned and signed) to a frame that decodes to
//! the same message. Signatures found in the input are checked against a fixed key, and
//! the header of every bad-CRC frame is read back.
#![no_main]

use apache_protocol::frame::{self, FeedResult, FrameDecoder, MAX_PLANNER_FRAME, MAX_PTU_FRAME};
use apache_protocol::planner::{HeadToPlanner, Request};
use apache_protocol::sign::{Key, Signer, Verifier};
use apache_protocol::ptu::{PtuCommand, PtuReply};
use libfuzzer_sys::fuzz_target;
use serde::{de::DeserializeOwned, Serialize};

fn check_round_trip<T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug>(
    seq: u16,
    msg: &T,
) {
    let mut buf = [0u8; MAX_PLANNER_FRAME];
    let n = frame::encode(seq, msg, &mut buf).expect("a decoded message re-encodes");
    let mut dec = FrameDecoder::<MAX_PLANNER_FRAME>::new();
    let mut got = None;
    for &b in &buf[..n] {
        if let Some(r) = dec.push(b) {
            got = Some(
                r.and_then(frame::decode::<T>)
                    .expect("a re-encoded frame decodes"),
            );
        }
    }
    let (s, m) = got.expect("the re-encoded frame is complete");
    assert_eq!(s, seq);
    assert_eq!(&m, msg);
    let key = Key::new([0x42; 32]);
    let mut signer = Signer::new(key.clone(), 1, 10);
    let mut verifier: Verifier<2> = Verifier::new(key, 10);
    let mut buf = [0u8; MAX_PLANNER_FRAME];
    let n = frame::encode_signed(seq, msg, &mut signer, &mut buf)
        .expect("a decoded message re-encodes signed");
    let mut dec = frame::Decoder::<T, MAX_PLANNER_FRAME>::new();
    let got: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut verifier))
        .collect();
    assert_eq!(got, vec![Ok((seq, m))]);
}

fn typed<T, const N: usize>(data: &[u8], chunk: usize)
where
    T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug,
{
    let mut dec = FrameDecoder::<N>::new();
    let mut verifier: Verifier<4> = Verifier::new(Key::new([0x42; 32]), 0);
    for mut c in data.chunks(chunk.max(1)) {
        loop {
            match dec.feed(c) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    let _ = frame.verify(&mut verifier);
                    if let Ok((seq, msg)) = frame::decode::<T>(frame) {
                        check_round_trip(seq, &msg);
                    }
                    c = remaining;
                }
                FeedResult::Error { remaining, .. } => {
                    if let Some(d) = dec.damaged() {
                        assert!(d.version == 1 || d.version == 2);
                    }
                    c = remaining;
                }
            }
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, data)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk);
    typed::<PtuCommand, MAX_PTU_FRAME>(data, chunk);
    typed::<PtuReply, MAX_PTU_FRAME>(data, chunk);
    typed::<Request, MAX_PLANNER_FRAME>(data, chunk);
    typed::<HeadToPlanner, MAX_PLANNER_FRAME>(data, chunk);
    // A tiny decoder exercises the overflow path constantly.
    let mut small = FrameDecoder::<8>::new();
    for &b in data {
        let _ = small.push(b);
    }
});
