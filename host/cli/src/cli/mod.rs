//! One module per `apache-head` subcommand.

pub mod config;
pub mod demo;
pub mod plan;
pub mod project;
pub mod register;
pub mod replay;
pub mod run;
