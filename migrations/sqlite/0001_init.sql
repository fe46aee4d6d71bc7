-- Tactician's schema. Every user-owned table references users(user_id) with ON DELETE CASCADE,
-- so erasing a user is one DELETE and cannot leave rows behind.

-- Server-wide values that must survive restarts: the decision-id secret, counters.
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value ANY NOT NULL
) STRICT;

-- A user exists once feedback or a demonstration is stored for it.
-- incarnation changes when a user is erased and comes back, so a training that started
-- before the erasure can tell that its data is gone and must not publish.
CREATE TABLE users (
    user_id     TEXT PRIMARY KEY,
    incarnation INTEGER NOT NULL UNIQUE,
    created_at  TEXT NOT NULL
) STRICT;

-- Feedback trials in stored order (seq): the order training reads them in, for determinism.
CREATE TABLE feedback (
    seq            INTEGER PRIMARY KEY AUTOINCREMENT,
    user_id        TEXT NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    event_id       TEXT NOT NULL,
    -- The decision this feedback redeems; unique per user so a decision counts once.
    decision_id    TEXT,
    front_gap_m    REAL NOT NULL,
    rear_gap_m     REAL NOT NULL,
    rear_speed_kph REAL NOT NULL,
    action         TEXT NOT NULL CHECK (action IN ('lane_change', 'lane_keep')),
    reward         INTEGER NOT NULL CHECK (reward IN (1, -1)),
    propensity     REAL NOT NULL,
    policy_source  TEXT,
    model_version  INTEGER,
    occurred_at    TEXT NOT NULL,
    received_at    TEXT NOT NULL,
    -- SHA-256 of the fields the client sent: a retry with the same event_id is a duplicate
    -- when it matches and a conflict when it does not.
    fingerprint    BLOB NOT NULL,
    UNIQUE (user_id, event_id)
) STRICT;
CREATE UNIQUE INDEX feedback_decision ON feedback (user_id, decision_id) WHERE decision_id IS NOT NULL;

-- The user's designated actions: the test set.
CREATE TABLE demonstrations (
    seq            INTEGER PRIMARY KEY AUTOINCREMENT,
    user_id        TEXT NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    event_id       TEXT NOT NULL,
    front_gap_m    REAL NOT NULL,
    rear_gap_m     REAL NOT NULL,
    rear_speed_kph REAL NOT NULL,
    action         TEXT NOT NULL CHECK (action IN ('lane_change', 'lane_keep')),
    occurred_at    TEXT NOT NULL,
    received_at    TEXT NOT NULL,
    fingerprint    BLOB NOT NULL,
    UNIQUE (user_id, event_id)
) STRICT;

-- Users waiting for a retrain, written in the same transaction as their feedback so a
-- restart loses none. Due at min(last + debounce, first + max delay), not before retry_at.
CREATE TABLE retrain_marks (
    user_id      TEXT PRIMARY KEY REFERENCES users(user_id) ON DELETE CASCADE,
    first_ms     INTEGER NOT NULL,
    last_ms      INTEGER NOT NULL,
    -- Highest feedback seq the mark covers; a retrain clears the mark only if it saw it.
    last_seq     INTEGER NOT NULL,
    attempts     INTEGER NOT NULL DEFAULT 0,
    retry_at_ms  INTEGER NOT NULL DEFAULT 0,
    last_error   TEXT
) STRICT;

-- Trained candidates, published or not; the newest 50 per user are kept.
CREATE TABLE model_versions (
    user_id           TEXT NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    version           INTEGER NOT NULL,
    trained_at        TEXT NOT NULL,
    published         INTEGER NOT NULL CHECK (published IN (0, 1)),
    verdict           TEXT NOT NULL,
    reasons           TEXT NOT NULL,  -- JSON array of strings
    feedback_events   INTEGER NOT NULL,
    consistency_ratio REAL,
    policy            TEXT NOT NULL,  -- JSON, network::Policy's serialised form
    report            TEXT NOT NULL,  -- JSON, trainer::TrainingReport
    PRIMARY KEY (user_id, version)
) STRICT;

-- The latest gate verdict per user, and the version being served.
CREATE TABLE user_state (
    user_id           TEXT PRIMARY KEY REFERENCES users(user_id) ON DELETE CASCADE,
    active_version    INTEGER,
    latest_version    INTEGER NOT NULL DEFAULT 0,
    verdict           TEXT,
    reasons           TEXT,
    gate_passed       INTEGER NOT NULL DEFAULT 0,
    -- Passed gate steps 1–2: the user's feedback may join the population model's pool.
    contributes       INTEGER NOT NULL DEFAULT 0,
    consistency_ratio REAL,
    trained_through   INTEGER NOT NULL DEFAULT 0,  -- feedback seq of the latest gate run
    evaluated_at      TEXT
) STRICT;
CREATE INDEX user_state_contributes ON user_state (contributes) WHERE contributes = 1;

-- Population model candidates; the row with published = 1 and the highest version serves.
CREATE TABLE population_versions (
    version           INTEGER PRIMARY KEY,
    trained_at        TEXT NOT NULL,
    published         INTEGER NOT NULL CHECK (published IN (0, 1)),
    verdict           TEXT NOT NULL,
    reasons           TEXT NOT NULL,
    contributors      TEXT NOT NULL,  -- JSON array of user ids
    fingerprint       BLOB NOT NULL,  -- of contributors and their data, to detect change
    feedback_events   INTEGER NOT NULL,
    policy            TEXT NOT NULL,
    report            TEXT NOT NULL
) STRICT;
