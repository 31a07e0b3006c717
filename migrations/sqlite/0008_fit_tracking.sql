-- What the tracking views need of each fit (analysis::tracking::TrackedFit as JSON),
-- written with the fit, so history, changes and trend read a few hundred bytes per fit
-- instead of the whole report. Fits stored before this column are filled in at start.
ALTER TABLE fits ADD COLUMN tracking TEXT;
