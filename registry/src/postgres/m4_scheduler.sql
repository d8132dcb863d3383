-- Registry schema 4 (as ../sqlite/m4_scheduler.sql): what collabd's scheduler needs to survive
-- a restart. One row per model (its state machine as JSON, with a revision for
-- compare-and-swap: two services never both advance a round), and one row per job it started
-- (spec and last status as JSON).
CREATE TABLE scheduler_states (
    model TEXT PRIMARY KEY,
    state TEXT NOT NULL,
    revision BIGINT NOT NULL,
    updated_at TEXT NOT NULL
);

CREATE TABLE jobs (
    id TEXT PRIMARY KEY,
    model TEXT NOT NULL,
    kind TEXT NOT NULL,
    state TEXT NOT NULL,
    spec TEXT NOT NULL,
    status TEXT,
    created_at TEXT NOT NULL,
    updated_at TEXT NOT NULL
);
CREATE INDEX jobs_by_model ON jobs(model, created_at);
