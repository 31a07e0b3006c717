-- no-transaction
-- Posterior jobs: a `posterior` job samples the posterior of one stored fit (its
-- measurement's likelihood, the sampler's settings in `request`, JSON) and stores the
-- result in `posteriors`, one per job. `jobs` is rebuilt, as SQLite cannot change a
-- CHECK in place: `kind` admits 'posterior', which, like a profile, names its fit and
-- measurement and so goes when they go. Foreign keys are off while the table is swapped
-- (see 0010).

PRAGMA foreign_keys = OFF;
BEGIN IMMEDIATE;

CREATE TABLE jobs_rebuilt (
    id              INTEGER PRIMARY KEY,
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

INSERT INTO jobs_rebuilt (id, measurement_id, model, state, fits_done, fits_planned, attempts,
                          locked_by, error, created_at, started_at, finished_at, updated_at,
                          kind, fit_id, lease_until, request)
SELECT id, measurement_id, model, state, fits_done, fits_planned, attempts,
       locked_by, error, created_at, started_at, finished_at, updated_at,
       kind, fit_id, lease_until, request
FROM jobs;

DROP TABLE jobs;
ALTER TABLE jobs_rebuilt RENAME TO jobs;

CREATE INDEX jobs_state ON jobs (state, id);
CREATE INDEX jobs_measurement ON jobs (measurement_id);
CREATE INDEX jobs_fit ON jobs (fit_id);
CREATE UNIQUE INDEX jobs_one_fit_per_model ON jobs (measurement_id, model) WHERE kind = 'fit';

CREATE TABLE posteriors (
    id          INTEGER PRIMARY KEY,
    job_id      INTEGER NOT NULL UNIQUE REFERENCES jobs (id) ON DELETE CASCADE,
    fit_id      INTEGER NOT NULL REFERENCES fits (id) ON DELETE CASCADE,
    result      TEXT NOT NULL,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX posteriors_fit ON posteriors (fit_id, id);

COMMIT;
PRAGMA foreign_keys = ON;
