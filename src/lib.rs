//! Root package `collab`: composition only. The `collab-data` CLI (and, in later steps,
//! the `collabd` service) wire the crates together; the crates hold the logic.

pub mod cli;
