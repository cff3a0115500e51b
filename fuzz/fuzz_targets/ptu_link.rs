//! Fuzzes the firmware's PTU-link handler past the CRC: the input is a sequence of
//! postcard payloads, each wrapped here in a frame with a valid CRC (and, when its flag
//! says so, a valid signature) and fed through the serial port (`QueueSerial`) of two
//! controllers on ideal axes, with control periods in between:
//!
//! - an unkeyed one, which runs every command it can decode: it must never panic, never
//!   hold limits wider than its build-time envelope, and once homed never command a
//!   reference outside its soft limits;
//! - a keyed one, fed the same payloads: it may run only the frames signed here, so it
//!   runs at most that many commands, and an unsigned `SetLimits` never changes its limits.
//!
//! Record layout: `flags:u8 ++ len:u8 ++ payload[len]`; flags bit 0 = sign the frame for the
//! keyed controller, bits 1..=3 = control periods to run after it (× 10 ms), bit 4 = raw
//! bytes (no framing: the decoder's resynchronisation).
#![no_main]

use core::convert::Infallible;

use apache_firmware::{
    AxisInputs, AxisIo, CanBus, Config, Controller, Hardware, LinkKey, QueueSerial, RamStore,
};
use apache_protocol::can::CanFrame;
use apache_protocol::frame;
use apache_protocol::ptu::{Limits, PTU_HOST_LINK_ID};
use apache_protocol::sign::{Key, Signer};
use libfuzzer_sys::fuzz_target;

const KEY: [u8; 32] = [0x24; 32];

/// An ideal velocity-source axis: duty × 86 °/s, switches from its angle.
#[derive(Default)]
struct Axis {
    angle: f64,
    duty: f64,
    enabled: bool,
}

impl AxisIo for Axis {
    fn read(&mut self) -> AxisInputs {
        AxisInputs {
            counts: (self.angle * 1000.0).floor() as i32,
            home: self.angle >= 0.0,
            limit_neg: self.angle <= -175.0,
            limit_pos: self.angle >= 175.0,
        }
    }
    fn drive(&mut self, duty: f32, enabled: bool) {
        self.duty = f64::from(duty);
        self.enabled = enabled;
    }
}

struct Released;
impl embedded_hal::digital::ErrorType for Released {
    type Error = Infallible;
}
impl embedded_hal::digital::InputPin for Released {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(false)
    }
}

#[derive(Default)]
struct Can;
impl CanBus for Can {
    type Frame = CanFrame;
    fn receive(&mut self) -> Option<CanFrame> {
        None
    }
    fn transmit(&mut self, _frame: &CanFrame) -> bool {
        true
    }
}

type Serial = QueueSerial<4096>;
type Ctl = Controller<Axis, Axis, Released, Serial, Can, RamStore>;

fn controller(key: Option<[u8; 32]>) -> Ctl {
    let mut cfg = Config::default();
    for ax in &mut cfg.axes {
        ax.gains.kff_vel = 1.0 / 86.0;
        ax.gains.kff_friction = 0.0;
        ax.gains.kff_acc = 0.0;
    }
    cfg.link_key = key.map(LinkKey);
    let hw = Hardware {
        pan: Axis {
            angle: 3.0,
            ..Axis::default()
        },
        tilt: Axis {
            angle: -2.0,
            ..Axis::default()
        },
        estop: Released,
        serial: Serial::default(),
        can: Can,
    };
    Controller::with_store(cfg, hw, RamStore::default()).expect("valid configuration")
}

fn tick(c: &mut Ctl) {
    c.step(1e-3);
    let hw = c.hardware_mut();
    for ax in [&mut hw.pan, &mut hw.tilt] {
        if ax.enabled {
            ax.angle += ax.duty * 86.0 * 1e-3;
        }
    }
    // The host side drains what the firmware sent (a full queue would only drop frames).
    hw.serial.tx.clear();
}

/// A frame around `payload` with a valid CRC: version 1, or version 2 signed by `signer`.
fn framed(seq: u16, payload: &[u8], signer: Option<&mut Signer>) -> Vec<u8> {
    let mut buf = [0u8; 2048];
    let n = frame::encode_payload(seq, payload, signer, &mut buf).expect("room for any payload");
    buf[..n].to_vec()
}

fn within(inner: &Limits, outer: &Limits) -> bool {
    inner.min.pan >= outer.min.pan
        && inner.min.tilt >= outer.min.tilt
        && inner.max.pan <= outer.max.pan
        && inner.max.tilt <= outer.max.tilt
        && inner.max_vel <= outer.max_vel
        && inner.max_acc <= outer.max_acc
}

fuzz_target!(|data: &[u8]| {
    let mut open = controller(None);
    let mut keyed = controller(Some(KEY));
    let keyed_limits = *keyed.limits();
    let mut signer = Signer::new(Key::new(KEY), PTU_HOST_LINK_ID, 1);
    let mut signed = 0u32;
    let mut rest = data;
    let mut seq = 0u16;
    while let [flags, len, tail @ ..] = rest {
        let n = usize::from(*len).min(tail.len());
        let (payload, next) = tail.split_at(n);
        rest = next;
        seq = seq.wrapping_add(1);
        let (to_open, to_keyed) = if flags & 0x10 != 0 {
            (payload.to_vec(), payload.to_vec())
        } else if flags & 1 != 0 {
            signed += 1;
            (
                framed(seq, payload, None),
                framed(seq, payload, Some(&mut signer)),
            )
        } else {
            let f = framed(seq, payload, None);
            (f.clone(), f)
        };
        open.hardware_mut().serial.rx.extend(&to_open);
        keyed.hardware_mut().serial.rx.extend(&to_keyed);
        let periods = 1 + 10 * u32::from((flags >> 1) & 7);
        for _ in 0..periods {
            tick(&mut open);
            tick(&mut keyed);
            let env = open.config().envelope;
            assert!(
                within(open.limits(), &env),
                "limits {:?} beyond {env:?}",
                open.limits()
            );
            if open.homed() {
                let l = *open.limits();
                let r = open.reference_deg();
                let tol = 0.05;
                assert!(
                    r[0] >= l.min.pan as f32 * 1e-3 - tol
                        && r[0] <= l.max.pan as f32 * 1e-3 + tol
                        && r[1] >= l.min.tilt as f32 * 1e-3 - tol
                        && r[1] <= l.max.tilt as f32 * 1e-3 + tol,
                    "reference {r:?} outside {l:?}"
                );
            }
        }
    }
    // Only the frames signed here reached the keyed controller's handler.
    assert!(
        keyed.stats().commands <= signed,
        "{} > {signed}",
        keyed.stats().commands
    );
    if signed == 0 {
        assert_eq!(*keyed.limits(), keyed_limits);
        assert_eq!(keyed.session(), None);
        assert!(!keyed.estop_command_latched());
    }
});
