//! Planner-link server: `Request` frames in, `HeadToPlanner` frames out, over any byte stream.
//!
//! Requests on one stream are answered in order, each with exactly one `Response`; a frame
//! whose CRC is good but whose payload is not a valid `Request` is answered with a Nack if
//! its request id can be read. Events from the daemon's broadcast are interleaved.

use std::sync::Arc;

use apache_protocol::frame::{self, FrameDecoder, MAX_PLANNER_FRAME};
use apache_protocol::planner::{nack, HeadToPlanner, NackCode, Request, Response};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, mpsc};

use crate::heartbeat::Heartbeat;
use crate::state::Inner;

/// The request id at the start of a postcard `Request` payload (a varint `u32`).
fn leading_id(payload: &[u8]) -> Option<u32> {
    postcard::take_from_bytes::<u32>(payload)
        .ok()
        .map(|(id, _)| id)
}

pub(crate) async fn serve<S: AsyncRead + AsyncWrite + Send + Unpin + 'static>(
    inner: Arc<Inner>,
    stream: S,
) {
    let (mut rd, wr) = tokio::io::split(stream);
    let (tx, rx) = mpsc::channel::<Response>(64);
    let events = inner.events.subscribe();
    let writer = tokio::spawn(write_loop(wr, rx, events));
    inner.track(writer.abort_handle());
    let link = inner.heartbeat.open();
    tracing::info!(link, "planner connected");
    let mut dec: Box<FrameDecoder<MAX_PLANNER_FRAME>> = Box::new(FrameDecoder::new());
    let mut buf = vec![0u8; 1024];
    'outer: loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        for &b in &buf[..n] {
            let req = match dec.push(b) {
                None => continue,
                Some(Err(e)) => {
                    tracing::debug!(error = %e, "bad planner frame");
                    continue;
                }
                Some(Ok(raw)) => {
                    // Any good frame is a sign of life (the planner heartbeat).
                    inner.heartbeat.heard(link);
                    match frame::decode::<Request>(raw) {
                        Ok((_, r)) => Ok(r),
                        Err(_) => Err(leading_id(raw.payload)),
                    }
                }
            };
            let resp = match req {
                Ok(r) => Heartbeat::scope(link, inner.clone().handle(r)).await,
                Err(Some(id)) => Response {
                    id,
                    body: nack(NackCode::InvalidArgument, "malformed request"),
                },
                Err(None) => continue,
            };
            if tx.send(resp).await.is_err() {
                break 'outer;
            }
        }
    }
    inner.heartbeat.close(link);
    drop(tx);
    let _ = writer.await;
    tracing::info!("planner disconnected");
}

async fn write_loop<W: AsyncWrite + Unpin>(
    mut wr: W,
    mut rx: mpsc::Receiver<Response>,
    mut events: broadcast::Receiver<apache_protocol::planner::Event>,
) {
    let mut seq: u16 = 0;
    let mut out = vec![0u8; MAX_PLANNER_FRAME];
    loop {
        let msg = tokio::select! {
            biased;
            r = rx.recv() => match r {
                Some(r) => HeadToPlanner::Response(r),
                None => return,
            },
            e = events.recv() => match e {
                Ok(e) => HeadToPlanner::Event(e),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(missed = n, "planner link too slow; events dropped");
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
        };
        seq = seq.wrapping_add(1);
        let Ok(n) = frame::encode(seq, &msg, &mut out) else {
            tracing::error!("planner message does not fit a frame");
            continue;
        };
        if wr.write_all(&out[..n]).await.is_err() || wr.flush().await.is_err() {
            return;
        }
    }
}
