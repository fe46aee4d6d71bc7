-- Bearer API tokens. Only a SHA-256 hash of each secret is stored.
-- user_id binds an hmi token to one user; it is deliberately not a foreign key: erasing the
-- user revokes the token (revoked_at) and keeps the record for the audit trail.
CREATE TABLE api_tokens (
    id          TEXT COLLATE "C" PRIMARY KEY,
    name        TEXT NOT NULL,
    role        TEXT NOT NULL CHECK (role IN ('fleet', 'hmi', 'dashboard', 'admin')),
    user_id     TEXT COLLATE "C",
    secret_hash BYTEA NOT NULL,
    created_at  TEXT NOT NULL,
    revoked_at  TEXT,
    CHECK ((role = 'hmi') = (user_id IS NOT NULL))
);
CREATE INDEX api_tokens_user ON api_tokens (user_id) WHERE user_id IS NOT NULL;

-- Bumped by every token change, so running servers notice a revocation made by another
-- process with one cheap read.
INSERT INTO meta (key, value) VALUES ('tokens_version', 0);
