//! Root package `collab`: composition only. The `collab-data` CLI and the `collabd` service
//! wire the crates together; the crates hold the logic.

pub mod cli;
pub mod service;
