-- no-transaction
-- Ids are never reused. Without AUTOINCREMENT SQLite gives a new row the largest id in
-- the table plus one, so deleting the newest participant, measurement, fit, job or key
-- and creating another handed the deleted one's id (and so its URL) to the new row: a
-- client holding /v1/participants/7 of a deleted person would read someone else. The
-- five tables whose ids are URLs are rebuilt with AUTOINCREMENT (SQLite cannot add it in
-- place), their rows, indexes and triggers kept; the sequence starts at each table's
-- largest id. PostgreSQL's identity columns never reuse ids, so its folder has no such
-- migration. Foreign keys are off while the tables are swapped (see 0010).

PRAGMA foreign_keys = OFF;
BEGIN IMMEDIATE;

-- The participant-version triggers (0007) name the tables being swapped: dropped first,
-- created again at the end.
DROP TRIGGER participant_version_on_update;
DROP TRIGGER participant_version_on_measurement_insert;
DROP TRIGGER participant_version_on_measurement_delete;
DROP TRIGGER participant_version_on_fit_insert;
DROP TRIGGER participant_version_on_fit_delete;

CREATE TABLE api_keys_rebuilt (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    hash        TEXT NOT NULL UNIQUE,
    role        TEXT NOT NULL CHECK (role IN ('read', 'write', 'admin')),
    label       TEXT,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    revoked_at  TEXT,
    last_used_at TEXT
);

INSERT INTO api_keys_rebuilt (id, hash, role, label, created_at, revoked_at, last_used_at)
SELECT id, hash, role, label, created_at, revoked_at, last_used_at FROM api_keys;

CREATE TABLE participants_rebuilt (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    external_id  TEXT NOT NULL UNIQUE,
    sex          TEXT NOT NULL CHECK (sex IN ('female', 'male', 'other')),
    birth_year   INTEGER NOT NULL,
    height_cm    REAL NOT NULL,
    cohort       TEXT,
    created_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    version      INTEGER NOT NULL DEFAULT 0
);

INSERT INTO participants_rebuilt (id, external_id, sex, birth_year, height_cm, cohort, created_at, updated_at, version)
SELECT id, external_id, sex, birth_year, height_cm, cohort, created_at, updated_at, version FROM participants;

CREATE TABLE measurements_rebuilt (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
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

INSERT INTO measurements_rebuilt (id, participant_id, measured_on, day_label, pressure_kind, input, prepared, created_at, updated_at)
SELECT id, participant_id, measured_on, day_label, pressure_kind, input, prepared, created_at, updated_at FROM measurements;

CREATE TABLE jobs_rebuilt (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    measurement_id  INTEGER REFERENCES measurements (id) ON DELETE CASCADE,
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
    updated_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    kind            TEXT NOT NULL DEFAULT 'fit'
                    CHECK (kind IN ('fit', 'profile', 'posterior', 'sensitivity', 'ssrm')),
    fit_id          INTEGER REFERENCES fits (id) ON DELETE CASCADE,
    lease_until     TEXT,
    request         TEXT,
    -- Fits, profiles and posteriors work on a measurement; profiles and posteriors on a
    -- fit; posteriors and analyses on a request.
    CHECK (kind NOT IN ('fit', 'profile', 'posterior') OR measurement_id IS NOT NULL),
    CHECK (kind NOT IN ('profile', 'posterior') OR fit_id IS NOT NULL),
    CHECK (kind IN ('fit', 'profile') OR request IS NOT NULL)
);

INSERT INTO jobs_rebuilt (id, measurement_id, model, state, fits_done, fits_planned, attempts, locked_by, error, created_at, started_at, finished_at, updated_at, kind, fit_id, lease_until, request)
SELECT id, measurement_id, model, state, fits_done, fits_planned, attempts, locked_by, error, created_at, started_at, finished_at, updated_at, kind, fit_id, lease_until, request FROM jobs;

CREATE TABLE fits_rebuilt (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    -- One result per job: a re-run after a crash cannot duplicate it.
    job_id          INTEGER NOT NULL UNIQUE REFERENCES jobs (id) ON DELETE CASCADE,
    measurement_id  INTEGER NOT NULL REFERENCES measurements (id) ON DELETE CASCADE,
    model           TEXT NOT NULL,
    result          TEXT NOT NULL,
    created_at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    tracking        TEXT
);

INSERT INTO fits_rebuilt (id, job_id, measurement_id, model, result, created_at, tracking)
SELECT id, job_id, measurement_id, model, result, created_at, tracking FROM fits;

DROP TABLE api_keys;
ALTER TABLE api_keys_rebuilt RENAME TO api_keys;

DROP TABLE participants;
ALTER TABLE participants_rebuilt RENAME TO participants;

DROP TABLE measurements;
ALTER TABLE measurements_rebuilt RENAME TO measurements;

DROP TABLE jobs;
ALTER TABLE jobs_rebuilt RENAME TO jobs;

DROP TABLE fits;
ALTER TABLE fits_rebuilt RENAME TO fits;

CREATE INDEX measurements_participant ON measurements (participant_id, id);

CREATE INDEX fits_measurement ON fits (measurement_id);

CREATE INDEX fits_untracked ON fits (id) WHERE tracking IS NULL;

CREATE INDEX jobs_state ON jobs (state, id);

CREATE INDEX jobs_measurement ON jobs (measurement_id);

CREATE INDEX jobs_fit ON jobs (fit_id);

CREATE UNIQUE INDEX jobs_one_fit_per_model ON jobs (measurement_id, model) WHERE kind = 'fit';

CREATE TRIGGER participant_version_on_update
AFTER UPDATE OF external_id, sex, birth_year, height_cm, cohort ON participants
BEGIN
    UPDATE participants SET version = version + 1 WHERE id = NEW.id;
END;

CREATE TRIGGER participant_version_on_measurement_insert AFTER INSERT ON measurements
BEGIN
    UPDATE participants SET version = version + 1 WHERE id = NEW.participant_id;
END;

CREATE TRIGGER participant_version_on_measurement_delete AFTER DELETE ON measurements
BEGIN
    UPDATE participants SET version = version + 1 WHERE id = OLD.participant_id;
END;

CREATE TRIGGER participant_version_on_fit_insert AFTER INSERT ON fits
BEGIN
    UPDATE participants SET version = version + 1
    WHERE id = (SELECT participant_id FROM measurements WHERE id = NEW.measurement_id);
END;

CREATE TRIGGER participant_version_on_fit_delete AFTER DELETE ON fits
BEGIN
    UPDATE participants SET version = version + 1
    WHERE id = (SELECT participant_id FROM measurements WHERE id = OLD.measurement_id);
END;

COMMIT;
PRAGMA foreign_keys = ON;
