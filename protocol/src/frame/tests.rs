use super::*;

fn frames(bytes: &[u8]) -> heapless::Vec<Result<(u16, u32), FrameError>, 16> {
    let mut dec: Decoder<u32, 32> = Decoder::new();
    let mut out = heapless::Vec::new();
    for &b in bytes {
        if let Some(r) = dec.push(b) {
            let _ = out.push(r);
        }
    }
    out
}

#[test]
fn round_trip_and_padding() {
    let mut buf = [0u8; 32];
    let n = encode(0x1234, &0xdead_beefu32, &mut buf).unwrap();
    assert_eq!(buf[n - 1], 0);
    assert!(!buf[..n - 1].contains(&0));
    let mut stream = [0u8; 40];
    stream[2..2 + n].copy_from_slice(&buf[..n]);
    assert_eq!(frames(&stream[..]).as_slice(), &[Ok((0x1234, 0xdead_beef))]);
}

#[test]
fn small_buffer_is_an_error() {
    let mut full = [0u8; 32];
    let n = encode(1, &7u32, &mut full).unwrap();
    for len in 0..n {
        let mut buf = [0u8; 32];
        assert_eq!(
            encode(1, &7u32, &mut buf[..len]),
            Err(FrameError::BufferTooSmall)
        );
    }
}

#[test]
fn overflow_then_resync() {
    let mut buf = [0u8; 32];
    let n = encode(5, &9u32, &mut buf).unwrap();
    let mut stream = [0xAAu8; 80];
    stream[40] = 0;
    stream[41..41 + n].copy_from_slice(&buf[..n]);
    let got = frames(&stream[..41 + n]);
    assert_eq!(got.as_slice(), &[Err(FrameError::Overflow), Ok((5, 9))]);
}

#[test]
fn cobs_long_runs() {
    // 254-byte runs exercise the 0xFF code path, on both sides of a zero.
    let mut data = [0x11u8; 600];
    data[254] = 0;
    data[509] = 0;
    let mut out = [0u8; 700];
    let mut w = CobsWriter::new(&mut out);
    for &b in &data {
        assert!(w.stuff(b));
    }
    let (pos, code_idx, code) = (w.pos, w.code_idx, w.code);
    out[code_idx] = code;
    let decoded = cobs_decode_in_place(&mut out[..pos]).unwrap();
    assert_eq!(decoded, &data[..]);
}

#[test]
fn long_frames_round_trip() {
    // Frames beyond 254 bytes cross COBS block boundaries, with and without zeros.
    for zero_every in [0usize, 1, 7, 254, 255] {
        let mut v = heapless::Vec::<u8, 600>::new();
        for i in 0..600 {
            let z = zero_every != 0 && i % zero_every == 0;
            v.push(if z { 0 } else { (i % 251) as u8 + 1 }).unwrap();
        }
        let mut buf = [0u8; max_encoded_len(603)];
        let n = encode(9, &v, &mut buf).unwrap();
        assert!(!buf[..n - 1].contains(&0));
        let mut dec: Decoder<heapless::Vec<u8, 600>, 700> = Decoder::new();
        let got: heapless::Vec<_, 2> = buf[..n].iter().filter_map(|b| dec.push(*b)).collect();
        assert_eq!(got.as_slice(), &[Ok((9, v))]);
    }
}

fn signer() -> (crate::sign::Key, Signer) {
    let key = crate::sign::Key::new([3; 32]);
    (key.clone(), Signer::new(key, 1, 1_000))
}

fn raw_of(frame: &[u8], out: &mut [u8]) -> usize {
    out[..frame.len() - 1].copy_from_slice(&frame[..frame.len() - 1]);
    cobs_decode_in_place(&mut out[..frame.len() - 1])
        .unwrap()
        .len()
}

#[test]
fn signed_round_trip_layout_and_replay() {
    let (key, mut s) = signer();
    let mut buf = [0u8; 64];
    let n = encode_signed(0x0102, &0xdead_beefu32, &mut s, &mut buf).unwrap();
    assert!(n <= max_signed_encoded_len(5));
    let mut raw = [0u8; 64];
    let len = raw_of(&buf[..n], &mut raw);
    // version, seq, payload (5-byte varint), signature (17), crc (4).
    assert_eq!(len, 3 + 5 + SIGNATURE_LEN + 4);
    assert_eq!(raw[..3], [SIGNED_VERSION, 0x02, 0x01]);
    let sig = Signature::from_bytes(&raw[8..8 + SIGNATURE_LEN]).unwrap();
    assert_eq!((sig.link_id, sig.counter), (1, 1_001));
    assert_eq!(
        sig.tag,
        crate::sign::compute_tag(&key, 1, 1_001, &raw[..8]),
        "the tag covers version ++ seq ++ payload"
    );
    let f = RawFrame::parse(&raw[..len]).unwrap();
    assert_eq!((f.seq, f.signature, f.version()), (0x0102, Some(sig), 2));
    let mut v: Verifier<2> = Verifier::new(key, 0);
    assert_eq!(f.verify(&mut v), Ok(()));
    assert!(matches!(f.verify(&mut v), Err(SignError::Stale { .. })));
    assert_eq!(decode::<u32>(f), Ok((0x0102, 0xdead_beef)));
}

#[test]
fn any_flipped_byte_of_a_signed_frame_is_refused() {
    let (key, mut s) = signer();
    let mut buf = [0u8; 64];
    let n = encode_signed(9, &0x1234_5678u32, &mut s, &mut buf).unwrap();
    let mut raw = [0u8; 64];
    let len = raw_of(&buf[..n], &mut raw);
    for i in 0..len - CRC_LEN {
        for bit in 0..8 {
            let mut r = raw;
            r[i] ^= 1 << bit;
            // Fix the CRC, so only the signature stands between the change and the receiver.
            let crc = FRAME_CRC.checksum(&r[..len - CRC_LEN]).to_le_bytes();
            r[len - CRC_LEN..len].copy_from_slice(&crc);
            let mut v: Verifier<2> = Verifier::new(key.clone(), 0);
            let ok = RawFrame::parse(&r[..len]).map(|f| f.verify(&mut v));
            assert!(!matches!(ok, Ok(Ok(()))), "byte {i} bit {bit}");
        }
    }
}

#[test]
fn unsigned_frames_are_refused_by_a_verifier_and_damaged_headers_survive() {
    let (key, _) = signer();
    let mut buf = [0u8; 32];
    let n = encode(3, &7u32, &mut buf).unwrap();
    let mut dec: Decoder<u32, 64> = Decoder::new();
    let mut v: Verifier<2> = Verifier::new(key, 0);
    let got: heapless::Vec<_, 2> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert_eq!(
        got.as_slice(),
        &[Err(FrameError::Unauthenticated(SignError::Unsigned))]
    );
    // A damaged payload: the CRC fails, the header can still be read.
    let mut raw = [0u8; 32];
    let len = raw_of(&buf[..n], &mut raw);
    raw[3] ^= 0x40;
    let mut framed = [0u8; 40];
    let mut w = CobsWriter::new(&mut framed);
    for &b in &raw[..len] {
        w.stuff(b);
    }
    let (pos, code_idx, code) = (w.pos, w.code_idx, w.code);
    framed[code_idx] = code;
    framed[pos] = 0;
    let mut fd: FrameDecoder<64> = FrameDecoder::new();
    let errs: heapless::Vec<_, 2> = framed[..=pos]
        .iter()
        .filter_map(|b| fd.push(*b).map(|r| r.map(|_| ())))
        .collect();
    assert_eq!(errs.as_slice(), &[Err(FrameError::BadCrc)]);
    let d = fd.damaged().unwrap();
    assert_eq!((d.version, d.seq, d.payload), (1, 3, &[0x47][..]));
    let _ = fd.push(0x11);
    assert_eq!(fd.damaged(), None);
}
