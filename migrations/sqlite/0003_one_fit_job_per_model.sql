-- One fit job per measurement and model. Uploads that named a model twice (`models`
-- was deduplicated only between neighbours) could queue several identical fit jobs;
-- the later duplicates, and the identical fits they stored, are removed, keeping the
-- first job of each (measurement, model).

DELETE FROM jobs
WHERE kind = 'fit'
  AND id NOT IN (SELECT MIN(id) FROM jobs WHERE kind = 'fit' GROUP BY measurement_id, model);

CREATE UNIQUE INDEX jobs_one_fit_per_model ON jobs (measurement_id, model) WHERE kind = 'fit';
