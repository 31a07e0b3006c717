-- Keys scoped to cohorts: a key with rows here sees and changes only participants whose
-- cohort is one of them (and what belongs to those participants); a key without rows is
-- unscoped. Removed with its key.
CREATE TABLE api_key_cohorts (
    key_id  BIGINT NOT NULL REFERENCES api_keys (id) ON DELETE CASCADE,
    cohort  TEXT NOT NULL,
    PRIMARY KEY (key_id, cohort)
);
CREATE INDEX participants_cohort ON participants (cohort, id);
