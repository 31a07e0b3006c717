-- A version per participant, raised whenever what its history, changes and trend show
-- can change: its own fields, a measurement added or removed, a fit stored or removed.
-- Those views send an ETag made of it, so a matching If-None-Match costs one indexed
-- read instead of rebuilding the view.

ALTER TABLE participants ADD COLUMN version INTEGER NOT NULL DEFAULT 0;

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
