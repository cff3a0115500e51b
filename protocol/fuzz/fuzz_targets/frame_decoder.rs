//! Fuzzes the COBS/CRC frame decoder: any byte stream, in any chunking, must not panic, and
//! every message it yields must re-encode to a frame that decodes to the same message.
#![no_main]

use apache_protocol::frame::{self, FeedResult, FrameDecoder, MAX_PLANNER_FRAME, MAX_PTU_FRAME};
use apache_protocol::planner::{HeadToPlanner, Request};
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
}

fn typed<T, const N: usize>(data: &[u8], chunk: usize)
where
    T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug,
{
    let mut dec = FrameDecoder::<N>::new();
    for mut c in data.chunks(chunk.max(1)) {
        loop {
            match dec.feed(c) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    if let Ok((seq, msg)) = frame::decode::<T>(frame) {
                        check_round_trip(seq, &msg);
                    }
                    c = remaining;
                }
                FeedResult::Error { remaining, .. } => c = remaining,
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
