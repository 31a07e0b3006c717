-- Fits still without a tracking view (stored before 0008) by id, so the check at every
-- start reads this index — empty once they are filled in — instead of every fit's row,
-- whose report comes before the tracking column.
CREATE INDEX fits_untracked ON fits (id) WHERE tracking IS NULL;
