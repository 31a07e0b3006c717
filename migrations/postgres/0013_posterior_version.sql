-- A stored posterior changes what the participant's change views show (their change
-- probabilities read it), so it raises the participant's version as a stored fit does;
-- a trigger, like the fits' ones, instead of a second statement in the queue's code.
CREATE FUNCTION participant_version_on_posterior() RETURNS TRIGGER LANGUAGE plpgsql AS $$
BEGIN
    PERFORM participant_version_bump(
        (SELECT m.participant_id FROM fits f JOIN measurements m ON m.id = f.measurement_id
         WHERE f.id = NEW.fit_id));
    RETURN NULL;
END $$;

CREATE TRIGGER participant_version_on_posterior_insert
    AFTER INSERT ON posteriors
    FOR EACH ROW EXECUTE FUNCTION participant_version_on_posterior();
