//! Fuzzes the CAN reassembler: any sequence of frames (ids and lengths unchecked) must not
//! panic, and every decoded message must re-encode to frames that decode to it again.
#![no_main]

use apache_protocol::can::{self, CanFrame, CanMessage, Reassembler};
use libfuzzer_sys::fuzz_target;

fn reassemble(frames: &[CanFrame]) -> Option<CanMessage> {
    let mut rx: Reassembler<1> = Reassembler::new();
    let mut last = None;
    for f in frames {
        last = rx.push(f).expect("re-encoded frames decode");
    }
    last
}

fuzz_target!(|data: &[u8]| {
    let mut rx: Reassembler<4> = Reassembler::new();
    // Each record: id (2 bytes LE), len (1 byte, deliberately unchecked), 8 data bytes.
    for rec in data.chunks_exact(11) {
        let mut d = [0u8; 8];
        d.copy_from_slice(&rec[3..]);
        let frame = CanFrame {
            id: u16::from_le_bytes([rec[0], rec[1]]),
            len: rec[2],
            data: d,
        };
        match rx.push(&frame) {
            Ok(Some(CanMessage::Command { node, seq, command })) => {
                let frames = can::encode_command(node, seq, &command).expect("in range");
                assert_eq!(
                    reassemble(&frames),
                    Some(CanMessage::Command { node, seq, command })
                );
            }
            Ok(Some(CanMessage::Reply { node, reply })) => {
                let frames = can::encode_reply(node, &reply).expect("valid node");
                assert_eq!(reassemble(&frames), Some(CanMessage::Reply { node, reply }));
            }
            Ok(Some(CanMessage::Unknown {
                function,
                node,
                data,
            })) => {
                assert_eq!(CanFrame::make_id(function, node), frame.id);
                assert_eq!(&data[..], frame.payload());
            }
            Ok(None) | Err(_) => {}
        }
    }
});
