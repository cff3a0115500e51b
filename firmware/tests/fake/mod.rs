//! Shared fake hardware for the firmware's own tests and benchmark: an ideal velocity-source
//! axis (duty × 86 °/s, like the real plant's steady state), switches derived from its angle.
#![allow(dead_code, missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::cell::Cell;
use core::convert::Infallible;
use std::collections::VecDeque;
use std::rc::Rc;

use apache_firmware::{AxisInputs, AxisIo, CanBus, Config, Controller, Hardware, QueueSerial};
use apache_protocol::can::CanFrame;
use apache_protocol::ptu::PtuCommand;

/// Degrees per second at full duty.
pub const SPEED_AT_FULL_DUTY: f64 = 86.0;

#[derive(Debug, Default)]
pub struct FakeAxis {
    pub angle: f64,
    pub duty: f64,
    pub enabled: bool,
    pub frozen: Option<i32>,
}

impl FakeAxis {
    pub fn integrate(&mut self, dt: f64) {
        if self.enabled {
            self.angle += self.duty * SPEED_AT_FULL_DUTY * dt;
        }
    }
}

impl AxisIo for FakeAxis {
    fn read(&mut self) -> AxisInputs {
        AxisInputs {
            counts: self.frozen.unwrap_or((self.angle * 1000.0).floor() as i32),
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

/// E-stop pin: low (pressed) while the cell is true.
#[derive(Debug, Clone, Default)]
pub struct FakeEstop(pub Rc<Cell<bool>>);

impl embedded_hal::digital::ErrorType for FakeEstop {
    type Error = Infallible;
}

impl embedded_hal::digital::InputPin for FakeEstop {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(!self.0.get())
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(self.0.get())
    }
}

/// The serial port of the tests: the firmware's own byte-queue port, with room for every
/// byte a test leaves undrained.
pub type FakeSerial = QueueSerial<{ 1 << 16 }>;

#[derive(Debug, Default)]
pub struct FakeCan {
    pub rx: VecDeque<CanFrame>,
    pub tx: Vec<CanFrame>,
}

impl CanBus for FakeCan {
    type Frame = CanFrame;
    fn receive(&mut self) -> Option<CanFrame> {
        self.rx.pop_front()
    }
    fn transmit(&mut self, frame: &CanFrame) -> bool {
        self.tx.push(*frame);
        true
    }
}

pub type FakeController = Controller<FakeAxis, FakeAxis, FakeEstop, FakeSerial, FakeCan>;

/// The configuration of a controller on fake hardware: velocity feedforward 1/86 per °/s,
/// no friction, no inertia (the fake axis is a pure velocity source).
pub fn fake_config() -> Config {
    let mut cfg = Config::default();
    for ax in &mut cfg.axes {
        ax.gains.kff_vel = (1.0 / SPEED_AT_FULL_DUTY) as f32;
        ax.gains.kff_friction = 0.0;
        ax.gains.kff_acc = 0.0;
    }
    cfg
}

/// The fake peripherals of a controller.
pub type FakeHardware = Hardware<FakeAxis, FakeAxis, FakeEstop, FakeSerial, FakeCan>;

/// Fake hardware with pan at `pan0`, tilt at `tilt0` (degrees), and the E-stop input.
pub fn fake_hardware(pan0: f64, tilt0: f64) -> (FakeHardware, Rc<Cell<bool>>) {
    let estop = Rc::new(Cell::new(false));
    let hw = Hardware {
        pan: FakeAxis {
            angle: pan0,
            ..FakeAxis::default()
        },
        tilt: FakeAxis {
            angle: tilt0,
            ..FakeAxis::default()
        },
        estop: FakeEstop(estop.clone()),
        serial: FakeSerial::default(),
        can: FakeCan::default(),
    };
    (hw, estop)
}

/// A controller on fake hardware; pan starts at `pan0`, tilt at `tilt0` (degrees).
pub fn controller(pan0: f64, tilt0: f64) -> (FakeController, Rc<Cell<bool>>) {
    let (hw, estop) = fake_hardware(pan0, tilt0);
    (
        Controller::new(fake_config(), hw).expect("valid config"),
        estop,
    )
}

/// One 1 ms period: controller step, then the fake axes integrate its outputs.
pub fn tick(c: &mut FakeController) {
    c.step(1e-3);
    let hw = c.hardware_mut();
    hw.pan.integrate(1e-3);
    hw.tilt.integrate(1e-3);
}

/// The session id the tests' controller heartbeats with.
pub const SESSION: u32 = 0x5EED;

/// Period `i` of a run: a heartbeat of [`SESSION`] every 50th period, then one tick.
pub fn step(c: &mut FakeController, i: u32) {
    if i.is_multiple_of(50) {
        let _ = c.command(PtuCommand::Heartbeat { session: SESSION });
    }
    tick(c);
}

/// Ticks `ms` periods, heartbeating as [`SESSION`] every 50 ms (and at the first).
pub fn run(c: &mut FakeController, ms: u32) {
    for i in 0..ms {
        step(c, i);
    }
}

/// A controller on fake hardware (pan 3°, tilt −2°) with [`SESSION`] open, homed, its
/// watchdog just fed (a full 250 ms ahead of the caller).
pub fn homed() -> FakeController {
    let (mut c, _) = controller(3.0, -2.0);
    c.command(PtuCommand::Heartbeat { session: SESSION })
        .unwrap();
    c.command(PtuCommand::Home).unwrap();
    for i in 0..5000 {
        step(&mut c, i);
        if c.homed() {
            c.command(PtuCommand::Heartbeat { session: SESSION })
                .unwrap();
            return c;
        }
    }
    panic!("not homed");
}
