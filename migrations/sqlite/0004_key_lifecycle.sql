-- Key lifecycle: a key can be revoked (it is then refused at once) and records when it
-- was last used (to the minute).

ALTER TABLE api_keys ADD COLUMN revoked_at TEXT;
ALTER TABLE api_keys ADD COLUMN last_used_at TEXT;
