-- Idempotency-Key on creating POSTs: the first request with a key (per API key) stores
-- what it created, in the creating transaction; a retry with the same key and request
-- gets that resource back instead of creating another.

CREATE TABLE idempotency_keys (
    api_key_id       INTEGER NOT NULL REFERENCES api_keys (id) ON DELETE CASCADE,
    idempotency_key  TEXT NOT NULL,
    request_hash     TEXT NOT NULL,
    resource         TEXT NOT NULL,
    created_at       TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    PRIMARY KEY (api_key_id, idempotency_key)
);
