//! The PTU over CAN: [`apache_protocol::can`] frames on a [`CanBus`] (socketcan on Linux, or
//! an in-memory bus of tokio channels for tests).

use std::future::Future;
use std::io;
use std::sync::Arc;

use apache_protocol::can::{encode_command, CanFrame, CanMessage, Reassembler};
use apache_protocol::ptu::{PtuCommand, PtuReply};
use tokio::sync::{mpsc, Mutex};

use super::ptu::{LinkError, PtuOpener, PtuTransport};

/// A CAN bus carrying classic frames.
pub trait CanBus: Send + 'static {
    /// Sends one frame.
    fn send(&mut self, f: CanFrame) -> impl Future<Output = io::Result<()>> + Send;
    /// Receives the next frame (cancel-safe).
    fn recv(&mut self) -> impl Future<Output = io::Result<CanFrame>> + Send;
}

/// Opens a [`CanBus`]; called again after the bus is lost.
pub trait CanOpener: Send + Sync + 'static {
    /// The bus it opens.
    type Bus: CanBus;
    /// Opens the bus once.
    fn open(&self) -> impl Future<Output = io::Result<Self::Bus>> + Send;
    /// A name for logs.
    fn describe(&self) -> String;
    /// The PTU's node id on the bus.
    fn node(&self) -> u8;
}

/// A SocketCAN interface (`can0`, `vcan0`).
#[derive(Debug, Clone)]
pub struct SocketCanOpener {
    /// Interface name.
    pub iface: String,
    /// PTU node id.
    pub node: u8,
}

/// An open SocketCAN socket.
pub struct SocketCanBus(socketcan::tokio::CanSocket);

impl CanBus for SocketCanBus {
    async fn send(&mut self, f: CanFrame) -> io::Result<()> {
        let frame: socketcan::CanFrame = f
            .to_frame()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "bad CAN frame"))?;
        self.0.write_frame(frame).await
    }

    async fn recv(&mut self) -> io::Result<CanFrame> {
        loop {
            let f = self.0.read_frame().await?;
            // Extended-id and remote frames belong to other devices on the bus.
            if let Ok(f) = CanFrame::from_frame(&f) {
                return Ok(f);
            }
        }
    }
}

impl CanOpener for SocketCanOpener {
    type Bus = SocketCanBus;

    async fn open(&self) -> io::Result<SocketCanBus> {
        socketcan::tokio::CanSocket::open(&self.iface).map(SocketCanBus)
    }

    fn describe(&self) -> String {
        format!("can {} node {}", self.iface, self.node)
    }

    fn node(&self) -> u8 {
        self.node
    }
}

/// One end of an in-memory CAN link: frames to and from the far end over tokio channels.
pub struct MemCanBus {
    /// Frames to the far end.
    pub tx: mpsc::Sender<CanFrame>,
    /// Frames from the far end.
    pub rx: mpsc::Receiver<CanFrame>,
}

impl MemCanBus {
    /// Two connected ends.
    pub fn pair(capacity: usize) -> (Self, Self) {
        let (a_tx, b_rx) = mpsc::channel(capacity);
        let (b_tx, a_rx) = mpsc::channel(capacity);
        (Self { tx: a_tx, rx: a_rx }, Self { tx: b_tx, rx: b_rx })
    }
}

impl CanBus for MemCanBus {
    async fn send(&mut self, f: CanFrame) -> io::Result<()> {
        self.tx
            .send(f)
            .await
            .map_err(|_| io::Error::new(io::ErrorKind::BrokenPipe, "bus closed"))
    }

    async fn recv(&mut self) -> io::Result<CanFrame> {
        self.rx
            .recv()
            .await
            .ok_or_else(|| io::Error::new(io::ErrorKind::BrokenPipe, "bus closed"))
    }
}

/// In-memory buses handed out one per `open` (a replugged adapter gets the next one).
pub struct MemCanOpener {
    buses: Arc<Mutex<mpsc::Receiver<MemCanBus>>>,
    node: u8,
}

impl MemCanOpener {
    /// An opener and the sender that plugs buses into it.
    pub fn new(node: u8) -> (Self, mpsc::Sender<MemCanBus>) {
        let (tx, rx) = mpsc::channel(4);
        (
            Self {
                buses: Arc::new(Mutex::new(rx)),
                node,
            },
            tx,
        )
    }
}

impl CanOpener for MemCanOpener {
    type Bus = MemCanBus;

    async fn open(&self) -> io::Result<MemCanBus> {
        self.buses
            .lock()
            .await
            .recv()
            .await
            .ok_or_else(|| io::Error::new(io::ErrorKind::NotConnected, "no more buses"))
    }

    fn describe(&self) -> String {
        format!("in-memory CAN node {}", self.node)
    }

    fn node(&self) -> u8 {
        self.node
    }
}

/// The PTU protocol over a [`CanBus`].
pub struct CanTransport<B> {
    bus: B,
    node: u8,
    rx: Box<Reassembler<4>>,
    /// Frames that did not decode (lost continuation, unknown function).
    pub bad_frames: u64,
}

impl<B: CanBus> PtuTransport for CanTransport<B> {
    async fn send(&mut self, seq: u16, cmd: &PtuCommand) -> Result<(), LinkError> {
        let frames = encode_command(self.node, seq, cmd).map_err(|e| {
            LinkError::Io(io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))
        })?;
        for f in frames {
            self.bus.send(f).await?;
        }
        Ok(())
    }

    async fn recv(&mut self) -> Result<PtuReply, LinkError> {
        loop {
            let f = self.bus.recv().await?;
            if f.node() != self.node {
                continue;
            }
            match self.rx.push(&f) {
                Ok(Some(CanMessage::Reply { reply, .. })) => return Ok(reply),
                Ok(_) => {}
                Err(_) => self.bad_frames += 1,
            }
        }
    }
}

/// Opens [`CanTransport`]s through a [`CanOpener`].
pub struct CanPtuOpener<O>(pub O);

impl<O: CanOpener> PtuOpener for CanPtuOpener<O> {
    type Transport = CanTransport<O::Bus>;

    async fn open(&self) -> io::Result<Self::Transport> {
        Ok(CanTransport {
            bus: self.0.open().await?,
            node: self.0.node(),
            rx: Box::new(Reassembler::new()),
            bad_frames: 0,
        })
    }

    fn describe(&self) -> String {
        self.0.describe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devices::ptu::{Ptu, PtuConfig, PtuError};
    use apache_protocol::can::encode_reply;
    use apache_protocol::ptu::{NackCode, PanTilt, PtuState};

    #[tokio::test(start_paused = true)]
    async fn commands_over_memory_can() {
        let (opener, plug) = MemCanOpener::new(3);
        let (host, mut far) = MemCanBus::pair(64);
        plug.send(host).await.unwrap();
        tokio::spawn(async move {
            let mut rx: Reassembler<4> = Reassembler::new();
            while let Ok(f) = far.recv().await {
                let Ok(Some(CanMessage::Command { seq, command, .. })) = rx.push(&f) else {
                    continue;
                };
                let reply = match command {
                    PtuCommand::Home => PtuReply::Nack {
                        seq,
                        code: NackCode::Busy,
                    },
                    PtuCommand::Heartbeat { .. } => PtuReply::State(PtuState {
                        position: PanTilt::new(5, 6),
                        ..Default::default()
                    }),
                    _ => PtuReply::Ack { seq },
                };
                for f in encode_reply(3, &reply).unwrap() {
                    let _ = far.send(f).await;
                }
            }
        });
        let ptu = Ptu::spawn_can(opener, PtuConfig::default());
        let mv = PtuCommand::MoveTo {
            target: PanTilt::new(1000, 0),
            max_vel: 1000,
            max_acc: 1000,
            sync: true,
        };
        assert_eq!(ptu.command(mv).await, Ok(()));
        assert_eq!(
            ptu.command(PtuCommand::Home).await,
            Err(PtuError::Nack(NackCode::Busy))
        );
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        assert_eq!(ptu.latest().unwrap().1.position, PanTilt::new(5, 6));
    }
}
