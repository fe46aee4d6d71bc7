-- Tactician's schema on PostgreSQL, numbered as SQLite's (migrations/sqlite/): migration N
-- makes the same change on both. Every user-owned table references users(user_id) with
-- ON DELETE CASCADE, so erasing a user is one DELETE and cannot leave rows behind.
-- Timestamps are RFC 3339 text, as on SQLite, so both stores read them with one parser. User
-- ids sort bytewise (COLLATE "C"), as on SQLite, whatever the database's locale: lists page
-- in the same order, and the population model reads its users in the same order.

-- Server-wide counters that must survive restarts.
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value BIGINT NOT NULL
);

-- Server-wide secrets (the decision-id secret): shared by every process on the database.
CREATE TABLE secrets (
    key   TEXT PRIMARY KEY,
    value BYTEA NOT NULL
);

-- A user exists once feedback or a demonstration is stored for it. incarnation changes when
-- a user is erased and comes back, so a training that started before the erasure can tell
-- that its data is gone and must not publish.
CREATE TABLE users (
    user_id     TEXT COLLATE "C" PRIMARY KEY,
    incarnation BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE,
    created_at  TEXT NOT NULL
);

-- Feedback trials in stored order (seq): the order training reads them in. Appends take a
-- transaction-level advisory lock before they draw seqs, so seqs commit in order (see
-- src/store/postgres/feedback.rs).
CREATE TABLE feedback (
    seq            BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    user_id        TEXT COLLATE "C" NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    event_id       TEXT NOT NULL,
    decision_id    TEXT,
    front_gap_m    DOUBLE PRECISION NOT NULL,
    rear_gap_m     DOUBLE PRECISION NOT NULL,
    rear_speed_kph DOUBLE PRECISION NOT NULL,
    action         TEXT NOT NULL CHECK (action IN ('lane_change', 'lane_keep')),
    reward         BIGINT NOT NULL CHECK (reward IN (1, -1)),
    propensity     DOUBLE PRECISION NOT NULL,
    policy_source  TEXT,
    model_version  BIGINT,
    occurred_at    TEXT NOT NULL,
    received_at    TEXT NOT NULL,
    fingerprint    BYTEA NOT NULL,
    UNIQUE (user_id, event_id)
);
CREATE UNIQUE INDEX feedback_decision ON feedback (user_id, decision_id) WHERE decision_id IS NOT NULL;
-- A user's training data, read in seq order.
CREATE INDEX feedback_by_user ON feedback (user_id, seq);

-- The user's designated actions: the test set.
CREATE TABLE demonstrations (
    seq            BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    user_id        TEXT COLLATE "C" NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    event_id       TEXT NOT NULL,
    front_gap_m    DOUBLE PRECISION NOT NULL,
    rear_gap_m     DOUBLE PRECISION NOT NULL,
    rear_speed_kph DOUBLE PRECISION NOT NULL,
    action         TEXT NOT NULL CHECK (action IN ('lane_change', 'lane_keep')),
    occurred_at    TEXT NOT NULL,
    received_at    TEXT NOT NULL,
    fingerprint    BYTEA NOT NULL,
    UNIQUE (user_id, event_id)
);

-- Users waiting for a retrain (replaced by the feedback log in migration 0004).
CREATE TABLE retrain_marks (
    user_id      TEXT COLLATE "C" PRIMARY KEY REFERENCES users(user_id) ON DELETE CASCADE,
    first_ms     BIGINT NOT NULL,
    last_ms      BIGINT NOT NULL,
    last_seq     BIGINT NOT NULL,
    attempts     BIGINT NOT NULL DEFAULT 0,
    retry_at_ms  BIGINT NOT NULL DEFAULT 0,
    last_error   TEXT
);

-- Trained candidates, published or not; the newest 50 per user are kept.
CREATE TABLE model_versions (
    user_id           TEXT COLLATE "C" NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    version           BIGINT NOT NULL,
    trained_at        TEXT NOT NULL,
    published         BOOLEAN NOT NULL,
    verdict           TEXT NOT NULL,
    reasons           TEXT NOT NULL,  -- JSON array of strings
    feedback_events   BIGINT NOT NULL,
    consistency_ratio DOUBLE PRECISION,
    policy            TEXT NOT NULL,  -- JSON, the learner's parameters
    report            TEXT NOT NULL,  -- JSON, trainer::TrainingReport
    PRIMARY KEY (user_id, version)
);

-- The latest gate verdict per user, and the version being served.
CREATE TABLE user_state (
    user_id           TEXT COLLATE "C" PRIMARY KEY REFERENCES users(user_id) ON DELETE CASCADE,
    active_version    BIGINT,
    latest_version    BIGINT NOT NULL DEFAULT 0,
    verdict           TEXT,
    reasons           TEXT,
    gate_passed       BOOLEAN NOT NULL DEFAULT FALSE,
    -- Passed gate steps 1–2: the user's feedback may join the population model's pool.
    contributes       BOOLEAN NOT NULL DEFAULT FALSE,
    consistency_ratio DOUBLE PRECISION,
    trained_through   BIGINT NOT NULL DEFAULT 0,  -- feedback seq of the latest gate run
    evaluated_at      TEXT
);
CREATE INDEX user_state_contributes ON user_state (contributes) WHERE contributes;

-- Population model candidates; the row with published and the highest version serves.
CREATE TABLE population_versions (
    version           BIGINT PRIMARY KEY,
    trained_at        TEXT NOT NULL,
    published         BOOLEAN NOT NULL,
    verdict           TEXT NOT NULL,
    reasons           TEXT NOT NULL,
    contributors      TEXT NOT NULL,  -- JSON array of user ids
    fingerprint       BYTEA NOT NULL, -- of contributors and their data, to detect change
    feedback_events   BIGINT NOT NULL,
    policy            TEXT NOT NULL,
    report            TEXT NOT NULL
);
