//! The client's signing settings: the shared key, the link id it signs as and the clock
//! tolerance for the daemon's frames.

use std::time::Duration;

use apache_protocol::planner::PLANNER_LINK_ID;
use apache_protocol::sign::Key;

use crate::ClientError;

/// How a client signs its requests and checks the daemon's frames.
#[derive(Debug, Clone)]
pub struct Signing {
    /// The key shared with the daemon.
    pub key: Key,
    /// The link id this client signs as ([`PLANNER_LINK_ID`] by default; give concurrent
    /// planners their own).
    pub link_id: u8,
    /// How far the daemon's clock may lag ours: daemon frames older than our start minus
    /// this are refused.
    pub clock_tolerance: Duration,
}

impl Signing {
    /// Signing with `key` as [`PLANNER_LINK_ID`], with a 60 s clock tolerance.
    pub fn new(key: Key) -> Self {
        Self {
            key,
            link_id: PLANNER_LINK_ID,
            clock_tolerance: Duration::from_secs(60),
        }
    }

    /// Reads the key from a key file (64 hexadecimal digits).
    pub fn from_key_file(path: &std::path::Path) -> Result<Self, ClientError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ClientError::KeyFile {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        let key = Key::from_hex(&text).map_err(|e| ClientError::KeyFile {
            file,
            reason: e.to_string(),
        })?;
        Ok(Self::new(key))
    }
}
