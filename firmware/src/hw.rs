//! The hardware seam: narrow traits the controller is generic over.
//!
//! A board support crate (or `hil-sim`) provides, per axis, an [`AxisHw`] built from
//! embedded-hal 1.0 peripherals (PWM channel, direction and enable pins, home and
//! end-of-travel switches) plus an [`Encoder`]; an E-stop input; a serial port implementing
//! `embedded_io::{Read, ReadReady, Write, WriteReady}`; and a CAN frame queue
//! implementing [`CanBus`]. Unused links take [`NoSerial`] / [`NoCan`](crate::controller::NoCan);
//! tests and simulations use the byte-queue port [`QueueSerial`].
//!
//! Pin errors are handled fail-safe: an input that cannot be read counts as *active*
//! (switch tripped, E-stop pressed); output errors are counted and otherwise ignored,
//! because there is nothing better a servo loop can do about them.

use core::convert::Infallible;

use embedded_hal::digital::{InputPin, OutputPin};
use embedded_hal::pwm::SetDutyCycle;
use heapless::Deque;

/// Position feedback: a quadrature counter (our own trait; embedded-hal has none).
pub trait Encoder {
    /// The current count (wrapping `i32`; counts per degree are configured).
    fn counts(&mut self) -> i32;
}

/// A CAN controller seen as a pair of frame queues (non-blocking).
pub trait CanBus {
    /// The frame type (the protocol's `CanFrame`).
    type Frame;
    /// Takes the next received frame, if any.
    fn receive(&mut self) -> Option<Self::Frame>;
    /// Queues a frame for transmission; `false` if the queue is full (the frame is dropped).
    fn transmit(&mut self, frame: &Self::Frame) -> bool;
}

/// Inputs of one axis sampled at the start of a control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AxisInputs {
    /// Encoder count.
    pub counts: i32,
    /// Home switch active.
    pub home: bool,
    /// Negative end-of-travel switch active.
    pub limit_neg: bool,
    /// Positive end-of-travel switch active.
    pub limit_pos: bool,
}

/// What the controller needs from one axis; implemented by [`AxisHw`] for embedded-hal
/// peripherals, and implementable directly by a board crate with unusual hardware.
pub trait AxisIo {
    /// Samples the encoder and the three switches.
    fn read(&mut self) -> AxisInputs;
    /// Drives the H-bridge: signed duty in `-1..=1` (positive = positive axis direction);
    /// `enabled = false` switches the bridge off (the motor coasts).
    fn drive(&mut self, duty: f32, enabled: bool);
}

/// One axis built from embedded-hal peripherals.
///
/// Switch inputs are active high (a board with active-low switches wraps its pins or
/// implements [`AxisIo`] itself). Direction high = positive motion.
#[derive(Debug)]
pub struct AxisHw<PWM, OUT, ENC, IN> {
    /// PWM channel of the H-bridge.
    pub pwm: PWM,
    /// Direction output.
    pub dir: OUT,
    /// H-bridge enable output.
    pub enable: OUT,
    /// Quadrature counter.
    pub encoder: ENC,
    /// Home switch (half-moon flag, active on the positive side).
    pub home: IN,
    /// Negative end-of-travel switch.
    pub limit_neg: IN,
    /// Positive end-of-travel switch.
    pub limit_pos: IN,
    /// Output errors seen (pins or PWM).
    pub output_errors: u32,
}

impl<PWM, OUT, ENC, IN> AxisHw<PWM, OUT, ENC, IN> {
    /// Bundles the peripherals of one axis.
    pub fn new(
        pwm: PWM,
        dir: OUT,
        enable: OUT,
        encoder: ENC,
        home: IN,
        limit_neg: IN,
        limit_pos: IN,
    ) -> Self {
        Self {
            pwm,
            dir,
            enable,
            encoder,
            home,
            limit_neg,
            limit_pos,
            output_errors: 0,
        }
    }
}

fn active<P: InputPin>(pin: &mut P) -> bool {
    // Fail safe: an unreadable switch counts as tripped.
    pin.is_high().unwrap_or(true)
}

impl<PWM, OUT, ENC, IN> AxisIo for AxisHw<PWM, OUT, ENC, IN>
where
    PWM: SetDutyCycle,
    OUT: OutputPin,
    ENC: Encoder,
    IN: InputPin,
{
    fn read(&mut self) -> AxisInputs {
        AxisInputs {
            counts: self.encoder.counts(),
            home: active(&mut self.home),
            limit_neg: active(&mut self.limit_neg),
            limit_pos: active(&mut self.limit_pos),
        }
    }

    fn drive(&mut self, duty: f32, enabled: bool) {
        let max = self.pwm.max_duty_cycle();
        let mag = if enabled {
            libm::fabsf(duty).min(1.0)
        } else {
            0.0
        };
        // `as` saturates, and mag <= 1 keeps the product within u16.
        let raw = (mag * f32::from(max) + 0.5) as u16;
        let mut ok = self.pwm.set_duty_cycle(raw.min(max)).is_ok();
        ok &= if duty >= 0.0 {
            self.dir.set_high().is_ok()
        } else {
            self.dir.set_low().is_ok()
        };
        ok &= if enabled {
            self.enable.set_high().is_ok()
        } else {
            self.enable.set_low().is_ok()
        };
        if !ok {
            self.output_errors = self.output_errors.saturating_add(1);
        }
    }
}

/// An absent serial link: never has bytes, swallows writes.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoSerial;

impl embedded_io::ErrorType for NoSerial {
    type Error = Infallible;
}

impl embedded_io::Read for NoSerial {
    fn read(&mut self, _buf: &mut [u8]) -> Result<usize, Infallible> {
        Ok(0)
    }
}

impl embedded_io::ReadReady for NoSerial {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        Ok(false)
    }
}

impl embedded_io::Write for NoSerial {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

impl embedded_io::WriteReady for NoSerial {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
}

/// A fixed-capacity FIFO of bytes, one direction of a [`QueueSerial`] (no allocation).
///
/// Pushing into a full queue drops the byte, as a UART's FIFO drops on overrun;
/// [`ByteQueue::push_slice`] says how many bytes it took.
#[derive(Debug, Clone, Default)]
pub struct ByteQueue<const N: usize>(Deque<u8, N>);

impl<const N: usize> ByteQueue<N> {
    /// An empty queue.
    pub const fn new() -> Self {
        Self(Deque::new())
    }

    /// Bytes queued.
    pub const fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether no byte is queued.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether the queue holds `N` bytes.
    pub fn is_full(&self) -> bool {
        self.0.is_full()
    }

    /// Forgets every queued byte.
    pub fn clear(&mut self) {
        self.0.clear();
    }

    /// Appends as many of `bytes` as fit; returns how many that was.
    pub fn push_slice(&mut self, bytes: &[u8]) -> usize {
        bytes
            .iter()
            .take_while(|&&b| self.0.push_back(b).is_ok())
            .count()
    }

    /// Takes the oldest byte.
    pub fn pop_front(&mut self) -> Option<u8> {
        self.0.pop_front()
    }

    /// Takes the queued bytes, oldest first (those not consumed stay queued).
    pub fn drain(&mut self) -> impl Iterator<Item = u8> + '_ {
        core::iter::from_fn(|| self.0.pop_front())
    }

    /// The queued bytes, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &u8> + '_ {
        self.0.iter()
    }
}

impl<const N: usize> Extend<u8> for ByteQueue<N> {
    fn extend<I: IntoIterator<Item = u8>>(&mut self, bytes: I) {
        for b in bytes {
            // Full: the rest is dropped, like a receive FIFO overrun.
            if self.0.push_back(b).is_err() {
                break;
            }
        }
    }
}

impl<'a, const N: usize> Extend<&'a u8> for ByteQueue<N> {
    fn extend<I: IntoIterator<Item = &'a u8>>(&mut self, bytes: I) {
        self.extend(bytes.into_iter().copied());
    }
}

/// A serial port over two byte queues, for tests and simulations (like smoltcp's
/// `phy::Loopback`): the other end of the link (a test, the simulator) pushes into `rx`
/// what the firmware is to read and takes from `tx` what the firmware wrote.
///
/// Never blocks: `read` returns 0 bytes and `write` accepts only what fits while `tx` is
/// full, and `read_ready` / `write_ready` say when that is (the controller asks them first,
/// as on a real UART). No allocation, so it runs on the target as well.
///
/// ```
/// use apache_firmware::hw::QueueSerial;
/// use embedded_io::{Read, Write, WriteReady};
///
/// let mut port = QueueSerial::<4>::default();
/// port.rx.extend(b"hi");
/// let mut buf = [0u8; 8];
/// assert_eq!(port.read(&mut buf).unwrap(), 2);
/// assert_eq!(port.write(b"hello").unwrap(), 4); // only 4 bytes fit
/// assert!(!port.write_ready().unwrap());
/// assert_eq!(port.tx.drain().collect::<Vec<u8>>(), b"hell");
/// ```
#[derive(Debug, Clone, Default)]
pub struct QueueSerial<const N: usize> {
    /// Bytes for the firmware to read (from the host), oldest first.
    pub rx: ByteQueue<N>,
    /// Bytes the firmware wrote (to the host), oldest first.
    pub tx: ByteQueue<N>,
}

impl<const N: usize> QueueSerial<N> {
    /// A port with both queues empty.
    pub const fn new() -> Self {
        Self {
            rx: ByteQueue::new(),
            tx: ByteQueue::new(),
        }
    }
}

impl<const N: usize> embedded_io::ErrorType for QueueSerial<N> {
    type Error = Infallible;
}

impl<const N: usize> embedded_io::Read for QueueSerial<N> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        Ok(buf
            .iter_mut()
            .map_while(|slot| self.rx.pop_front().map(|b| *slot = b))
            .count())
    }
}

impl<const N: usize> embedded_io::ReadReady for QueueSerial<N> {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        Ok(!self.rx.is_empty())
    }
}

impl<const N: usize> embedded_io::Write for QueueSerial<N> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        Ok(self.tx.push_slice(buf))
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

impl<const N: usize> embedded_io::WriteReady for QueueSerial<N> {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(!self.tx.is_full())
    }
}

/// The peripherals of the whole PTU, handed to [`crate::Controller::new`] and given back by
/// [`crate::Controller::release`].
#[derive(Debug)]
pub struct Hardware<PAN, TILT, ESTOP, SER, CAN> {
    /// Pan axis.
    pub pan: PAN,
    /// Tilt axis.
    pub tilt: TILT,
    /// E-stop input, active low (low = pressed), latched by the controller.
    pub estop: ESTOP,
    /// Serial link to the host.
    pub serial: SER,
    /// CAN link to the host.
    pub can: CAN,
}
