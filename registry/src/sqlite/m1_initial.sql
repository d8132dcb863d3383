-- Registry schema 1: models, artifacts, versions, aliases, evaluations, decisions, audit log.
CREATE TABLE models (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    created_at  TEXT NOT NULL,
    created_by  TEXT NOT NULL
);

-- Content-addressed checkpoint copies: sha256 of the manifest (files: JSON list of
-- {path, size, sha256, mtime_ns}).
CREATE TABLE artifacts (
    sha256      TEXT PRIMARY KEY,
    size        INTEGER NOT NULL,
    files       TEXT NOT NULL,
    created_at  TEXT NOT NULL
);

CREATE TABLE versions (
    id                      INTEGER PRIMARY KEY,
    model_id                INTEGER NOT NULL REFERENCES models(id),
    version                 INTEGER NOT NULL CHECK (version >= 1),
    artifact_sha256         TEXT NOT NULL REFERENCES artifacts(sha256),
    uri                     TEXT NOT NULL,
    size                    INTEGER NOT NULL,
    weights_sha256          TEXT NOT NULL,
    policy                  TEXT NOT NULL,
    parent_id               INTEGER REFERENCES versions(id),
    dataset_dir             TEXT,
    dataset_version         INTEGER,
    dataset_commit_sha256   TEXT,
    training_config         TEXT NOT NULL,
    metrics                 TEXT NOT NULL,
    lineage                 TEXT NOT NULL,
    created_at              TEXT NOT NULL,
    created_by              TEXT NOT NULL,
    UNIQUE (model_id, version)
);
CREATE INDEX versions_by_weights ON versions(weights_sha256);

CREATE TABLE aliases (
    model_id    INTEGER NOT NULL REFERENCES models(id),
    name        TEXT NOT NULL,
    version_id  INTEGER NOT NULL REFERENCES versions(id),
    updated_at  TEXT NOT NULL,
    PRIMARY KEY (model_id, name)
) WITHOUT ROWID;

CREATE TABLE evaluations (
    id                  INTEGER PRIMARY KEY,
    version_id          INTEGER NOT NULL REFERENCES versions(id),
    suite               TEXT NOT NULL,
    seed_set            TEXT NOT NULL,
    mode                TEXT NOT NULL,
    expert              TEXT,
    status              TEXT NOT NULL CHECK (status IN ('complete', 'partial', 'failed')),
    suite_fingerprint   TEXT,
    summary             TEXT NOT NULL,
    source              TEXT,
    created_at          TEXT NOT NULL,
    created_by          TEXT NOT NULL
);
CREATE INDEX evaluations_by_version ON evaluations(version_id);

CREATE TABLE evaluation_episodes (
    evaluation_id   INTEGER NOT NULL REFERENCES evaluations(id),
    task            TEXT NOT NULL,
    variant         INTEGER NOT NULL,
    seed            TEXT NOT NULL,
    success         INTEGER NOT NULL CHECK (success IN (0, 1)),
    steps           INTEGER NOT NULL,
    expert_steps    INTEGER NOT NULL,
    PRIMARY KEY (evaluation_id, task, variant, seed)
) WITHOUT ROWID;

CREATE TABLE decisions (
    id              INTEGER PRIMARY KEY,
    model_id        INTEGER NOT NULL REFERENCES models(id),
    candidate_id    INTEGER NOT NULL REFERENCES versions(id),
    incumbent_id    INTEGER REFERENCES versions(id),
    alias           TEXT NOT NULL,
    outcome         TEXT NOT NULL CHECK (outcome IN ('pass', 'fail', 'refused', 'forced')),
    reasons         TEXT NOT NULL,
    evidence        TEXT NOT NULL,
    created_at      TEXT NOT NULL,
    created_by      TEXT NOT NULL
);

-- The audit log: seq counts every alias move of the registry from 1, without gaps.
CREATE TABLE alias_events (
    seq             INTEGER PRIMARY KEY,
    model_id        INTEGER NOT NULL REFERENCES models(id),
    alias           TEXT NOT NULL,
    from_version_id INTEGER REFERENCES versions(id),
    to_version_id   INTEGER NOT NULL REFERENCES versions(id),
    kind            TEXT NOT NULL CHECK (kind IN ('promote', 'force', 'rollback')),
    who             TEXT NOT NULL,
    why             TEXT NOT NULL,
    at              TEXT NOT NULL,
    decision_id     INTEGER REFERENCES decisions(id)
);
