-- hemotwin's store: participants, their visits (measurements), fit jobs and results,
-- and hashed API keys. Timestamps are UTC RFC 3339 strings with milliseconds, so they
-- sort as text.

CREATE TABLE api_keys (
    id          INTEGER PRIMARY KEY,
    hash        TEXT NOT NULL UNIQUE,
    role        TEXT NOT NULL CHECK (role IN ('read', 'write', 'admin')),
    label       TEXT,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

CREATE TABLE participants (
    id           INTEGER PRIMARY KEY,
    external_id  TEXT NOT NULL UNIQUE,
    sex          TEXT NOT NULL CHECK (sex IN ('female', 'male', 'other')),
    birth_year   INTEGER NOT NULL,
    height_cm    REAL NOT NULL,
    cohort       TEXT,
    created_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

CREATE TABLE measurements (
    id              INTEGER PRIMARY KEY,
    participant_id  INTEGER NOT NULL REFERENCES participants (id) ON DELETE CASCADE,
    measured_on     TEXT,
    day_label       TEXT,
    pressure_kind   TEXT NOT NULL CHECK (pressure_kind IN ('carotid', 'finger', 'aortic')),
    -- The request as accepted (validated JSON), and the cycle the fits use.
    input           TEXT NOT NULL,
    prepared        TEXT NOT NULL,
    created_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX measurements_participant ON measurements (participant_id, id);

CREATE TABLE jobs (
    id              INTEGER PRIMARY KEY,
    measurement_id  INTEGER NOT NULL REFERENCES measurements (id) ON DELETE CASCADE,
    model           TEXT NOT NULL CHECK (model IN ('open', 'closed')),
    state           TEXT NOT NULL DEFAULT 'queued'
                    CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    fits_done       INTEGER NOT NULL DEFAULT 0,
    fits_planned    INTEGER NOT NULL,
    attempts        INTEGER NOT NULL DEFAULT 0,
    locked_by       TEXT,
    error           TEXT,
    created_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    started_at      TEXT,
    finished_at     TEXT,
    updated_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX jobs_state ON jobs (state, id);
CREATE INDEX jobs_measurement ON jobs (measurement_id);

CREATE TABLE fits (
    id              INTEGER PRIMARY KEY,
    -- One result per job: a re-run after a crash cannot duplicate it.
    job_id          INTEGER NOT NULL UNIQUE REFERENCES jobs (id) ON DELETE CASCADE,
    measurement_id  INTEGER NOT NULL REFERENCES measurements (id) ON DELETE CASCADE,
    model           TEXT NOT NULL,
    result          TEXT NOT NULL,
    created_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX fits_measurement ON fits (measurement_id);
