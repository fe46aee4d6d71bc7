-- One row per erasure, so that a decision id issued before a user was erased cannot be
-- redeemed after it (redeeming it would re-create the user). A row keeps the SHA-256 of the
-- user id and the erasure time, nothing else; rows older than the decision lifetime are
-- deleted, since no decision id they could refuse is still valid.
CREATE TABLE erasures (
    user_hash BLOB NOT NULL,
    erased_ms INTEGER NOT NULL
);
CREATE INDEX erasures_by_user ON erasures (user_hash, erased_ms);
