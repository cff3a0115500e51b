use super::*;
use crate::ptu::PtuState;

#[test]
fn i24_sign_extension() {
    for v in [I24_MIN, -1, 0, 1, I24_MAX] {
        let f = W::new().i24(v).unwrap().frame(0, 0);
        assert_eq!(R::new(f.payload(), 3).unwrap().i24(), v);
    }
    assert_eq!(W::new().i24(I24_MAX + 1).err(), Some(CanError::OutOfRange));
    assert_eq!(W::new().u24(U24_MAX + 1).err(), Some(CanError::OutOfRange));
}

#[test]
fn continuation_without_first_is_rejected() {
    let frames = encode_command(
        3,
        0x0102,
        &PtuCommand::Sweep {
            from: PanTilt::new(1, 2),
            to: PanTilt::new(3, 4),
            velocity: 5,
        },
    )
    .unwrap();
    let mut rx: Reassembler<2> = Reassembler::new();
    assert_eq!(rx.push(&frames[1]), Err(CanError::UnexpectedFrame));
    assert_eq!(rx.push(&frames[0]), Ok(None));
    assert_eq!(rx.push(&frames[2]), Err(CanError::UnexpectedFrame));
    // The failed join consumed the partial: B now has no predecessor either.
    assert_eq!(rx.push(&frames[1]), Err(CanError::UnexpectedFrame));
}

#[test]
fn stale_tag_is_rejected_and_restart_reported() {
    let mv = |seq| {
        encode_command(
            1,
            seq,
            &PtuCommand::MoveTo {
                target: PanTilt::new(0, 0),
                max_vel: 1,
                max_acc: 1,
                sync: false,
            },
        )
        .unwrap()
    };
    let (a, b) = (mv(7), mv(8));
    let mut rx: Reassembler<1> = Reassembler::new();
    assert_eq!(rx.push(&a[0]), Ok(None));
    assert_eq!(rx.push(&b[1]), Err(CanError::UnexpectedFrame));
    assert_eq!(rx.push(&a[0]), Ok(None));
    assert_eq!(rx.push(&b[0]), Err(CanError::Interrupted));
    assert!(matches!(
        rx.push(&b[1]),
        Ok(Some(CanMessage::Command { seq: 8, .. }))
    ));
}

#[test]
fn stop_kinds_and_heartbeat_lengths_are_checked() {
    let f = |id: u16, d: &[u8]| CanFrame::from_parts(id, d).unwrap();
    let stop = CanFrame::make_id(function::STOP, 1);
    let control = CanFrame::make_id(function::CONTROL, 1);
    let mut rx: Reassembler<1> = Reassembler::new();
    assert!(matches!(
        rx.push(&f(stop, &[1, 0, 1])),
        Ok(Some(CanMessage::Command {
            command: PtuCommand::EStop,
            ..
        }))
    ));
    // An unknown stop kind is not silently taken for a plain Stop.
    assert_eq!(rx.push(&f(stop, &[1, 0, 2])), Err(CanError::BadData));
    // A heartbeat without its session id is refused, not read as session 0.
    assert_eq!(rx.push(&f(control, &[1, 0, 3])), Err(CanError::BadLength));
    assert_eq!(
        rx.push(&f(control, &[1, 0, 7, 0, 2])),
        Err(CanError::BadData)
    );
}

#[test]
fn too_many_nodes() {
    let a = encode_reply(1, &PtuReply::State(PtuState::default())).unwrap();
    let b = encode_reply(2, &PtuReply::State(PtuState::default())).unwrap();
    let mut rx: Reassembler<1> = Reassembler::new();
    assert_eq!(rx.push(&a[0]), Ok(None));
    assert_eq!(rx.push(&b[0]), Err(CanError::TooManyNodes));
}
