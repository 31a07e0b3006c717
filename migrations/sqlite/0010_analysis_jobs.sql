-- no-transaction
-- Analysis jobs: a Sobol sensitivity study or a stepwise subset reduction (SSRM) runs
-- as a job but fits no measurement (a study around a fitted twin names its fit and
-- measurement, so it goes when they go). `jobs` is rebuilt, as SQLite cannot change a
-- CHECK or drop a NOT NULL in place: `measurement_id` may be NULL for analyses, `kind`
-- admits 'sensitivity' and 'ssrm', and `request` keeps the study's resolved set-up
-- (JSON), so a job reruns exactly what was accepted. Their results go to `analyses`,
-- one per job.
--
-- `fits` and `profiles` reference `jobs`: foreign keys are off while the table is
-- swapped (a PRAGMA that only works outside a transaction, hence `no-transaction`
-- above), and the swap itself is one transaction.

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
                    CHECK (kind IN ('fit', 'profile', 'sensitivity', 'ssrm')),
    fit_id          INTEGER REFERENCES fits (id) ON DELETE CASCADE,
    lease_until     TEXT,
    request         TEXT,
    -- Fits and profiles work on a measurement; a profile on a fit; analyses on a request.
    CHECK (kind NOT IN ('fit', 'profile') OR measurement_id IS NOT NULL),
    CHECK (kind <> 'profile' OR fit_id IS NOT NULL),
    CHECK (kind IN ('fit', 'profile') OR request IS NOT NULL)
);

INSERT INTO jobs_rebuilt (id, measurement_id, model, state, fits_done, fits_planned, attempts,
                          locked_by, error, created_at, started_at, finished_at, updated_at,
                          kind, fit_id, lease_until)
SELECT id, measurement_id, model, state, fits_done, fits_planned, attempts,
       locked_by, error, created_at, started_at, finished_at, updated_at,
       kind, fit_id, lease_until
FROM jobs;

DROP TABLE jobs;
ALTER TABLE jobs_rebuilt RENAME TO jobs;

CREATE INDEX jobs_state ON jobs (state, id);
CREATE INDEX jobs_measurement ON jobs (measurement_id);
CREATE INDEX jobs_fit ON jobs (fit_id);
CREATE UNIQUE INDEX jobs_one_fit_per_model ON jobs (measurement_id, model) WHERE kind = 'fit';

CREATE TABLE analyses (
    job_id      INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    result      TEXT NOT NULL,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

COMMIT;
PRAGMA foreign_keys = ON;
