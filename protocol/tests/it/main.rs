//! The integration tests of `apache-protocol`, one binary: golden byte vectors of every
//! message and property tests of every link.

mod golden;
mod props;
