//! collab-registry: the model registry of the flywheel.
//!
//! A registry is a directory: `registry.db` (SQLite, behind the [`Store`] trait) and
//! `artifacts/` (checkpoints, content-addressed by sha256, verified on resolve and fetch).
//! With a `postgres://` database URL ([`Registry::open_with_database`]) the records live in
//! PostgreSQL instead ([`PostgresStore`]) and the directory holds only the artifacts.
//! [`Registry`] is the API: register checkpoints as numbered versions with their lineage,
//! record evaluations with per-episode outcomes, run the paired promotion [`gate`], move
//! aliases (audited, compare-and-swap), roll back, and trace a version to the episodes and
//! operators whose steps trained it. Format and gate statistics: `docs/registry.md`.

pub mod artifacts;
pub mod checkpoint;
pub mod error;
pub mod evaluation;
pub mod gate;
pub mod lineage;
pub mod model_ref;
pub mod postgres;
pub mod records;
pub mod registry;
pub mod sqlite;
pub mod store;

pub use crate::postgres::PostgresStore;
pub use error::{RegistryError, Result};
pub use evaluation::parse_evaluation;
pub use gate::Rules;
pub use lineage::Lineage;
pub use model_ref::{ModelRef, Selector};
pub use records::*;
pub use registry::{current_user, Promotion, Registry, Resolved};
pub use sqlite::SqliteStore;
pub use store::Store;
