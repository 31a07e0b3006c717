-- Profile-likelihood jobs: a job is now of a kind. `fit` jobs fit a measurement with a
-- model (as before); `profile` jobs profile every free parameter of one stored fit and
-- store the result in `profiles`, one per job.

ALTER TABLE jobs ADD COLUMN kind TEXT NOT NULL DEFAULT 'fit' CHECK (kind IN ('fit', 'profile'));
ALTER TABLE jobs ADD COLUMN fit_id INTEGER REFERENCES fits (id) ON DELETE CASCADE;

CREATE TABLE profiles (
    id          INTEGER PRIMARY KEY,
    job_id      INTEGER NOT NULL UNIQUE REFERENCES jobs (id) ON DELETE CASCADE,
    fit_id      INTEGER NOT NULL REFERENCES fits (id) ON DELETE CASCADE,
    result      TEXT NOT NULL,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX profiles_fit ON profiles (fit_id, id);
CREATE INDEX jobs_fit ON jobs (fit_id);
