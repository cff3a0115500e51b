//! Fuzzes the typed decoders past the CRC: the input (after a selector byte) is a postcard
//! payload, wrapped here in a frame with a valid CRC, unsigned and signed with a valid
//! signature, and run through the frame decoder into the message type the selector names
//! (PTU command, PTU reply, planner request, head-to-planner message). The frame and line
//! targets stop at the CRC; this one reaches every message's deserialiser. Every message
//! decoded must re-encode within its link's `MAX_*_FRAME` and decode back to itself.
#![no_main]

use apache_protocol::frame::{self, FrameDecoder, MAX_PLANNER_FRAME, MAX_PTU_FRAME};
use apache_protocol::planner::{HeadToPlanner, Request};
use apache_protocol::ptu::{PtuCommand, PtuReply};
use apache_protocol::sign::{Key, Signer, Verifier};
use libfuzzer_sys::fuzz_target;
use serde::{de::DeserializeOwned, Serialize};

/// A frame around `payload` with a valid CRC: version 1, or version 2 signed by `signer`.
fn frame_around(seq: u16, payload: &[u8], signer: Option<&mut Signer>) -> Vec<u8> {
    let mut buf = [0u8; 2048];
    let n = frame::encode_payload(seq, payload, signer, &mut buf).expect("room for any payload");
    buf[..n].to_vec()
}

/// Decodes `wire` (one frame) with a decoder big enough for any payload.
fn decode_one<T: DeserializeOwned>(
    wire: &[u8],
    verifier: Option<&mut Verifier<1>>,
) -> Option<Result<(u16, T), frame::FrameError>> {
    let mut dec = Box::new(FrameDecoder::<1024>::new());
    let mut out = None;
    let mut verifier = verifier;
    for &b in wire {
        if let Some(r) = dec.push(b) {
            out = Some(r.and_then(|raw| match verifier.as_deref_mut() {
                Some(v) => frame::decode_verified::<T, 1>(raw, v),
                None => frame::decode::<T>(raw),
            }));
        }
    }
    out
}

fn check<T, const MAX: usize>(payload: &[u8])
where
    T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug,
{
    let plain = decode_one::<T>(&frame_around(7, payload, None), None)
        .expect("a complete frame yields a result");
    let key = Key::new([0x33; 32]);
    let mut signer = Signer::new(key.clone(), 5, 100);
    let mut verifier: Verifier<1> = Verifier::new(key, 0);
    let signed = decode_one::<T>(
        &frame_around(7, payload, Some(&mut signer)),
        Some(&mut verifier),
    )
    .expect("a complete frame yields a result");
    // The signature changes nothing about what the payload decodes to.
    assert_eq!(plain.is_ok(), signed.is_ok());
    let Ok((seq, msg)) = plain else {
        return;
    };
    assert_eq!(seq, 7);
    assert_eq!(signed.as_ref().ok().map(|(_, m)| m), Some(&msg));
    let mut buf = [0u8; MAX];
    let n = frame::encode_signed(seq, &msg, &mut signer, &mut buf)
        .expect("a decoded message fits its link's largest signed frame");
    let back = decode_one::<T>(&buf[..n], Some(&mut verifier)).expect("complete");
    assert_eq!(back, Ok((seq, msg)));
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, payload)) = data.split_first() else {
        return;
    };
    // Longer than any message: both frames would only overflow the decoder.
    if payload.len() > 512 {
        return;
    }
    match sel % 4 {
        0 => check::<PtuCommand, MAX_PTU_FRAME>(payload),
        1 => check::<PtuReply, MAX_PTU_FRAME>(payload),
        2 => check::<Request, MAX_PLANNER_FRAME>(payload),
        _ => check::<HeadToPlanner, MAX_PLANNER_FRAME>(payload),
    }
});
