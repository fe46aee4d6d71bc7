-- What the dashboard (/ui) shows that was not kept before.

-- The step that settled the latest verdict (learn::gate::GateStep), which the fleet page
-- counts, and the published model's validation accuracy, whose distribution it draws: both
-- aggregated in SQL over every user. Rows from before are filled in from what they hold: the
-- reasons name the step that stopped a run, and the report holds the accuracy.
ALTER TABLE user_state ADD COLUMN step TEXT;
ALTER TABLE user_state ADD COLUMN active_accuracy REAL;
UPDATE user_state SET step = CASE
    WHEN verdict IS NULL THEN NULL
    WHEN verdict = 'collecting' THEN 'data'
    WHEN verdict = 'passed' THEN 'passed'
    WHEN reasons LIKE '%could not be trained%' THEN 'training'
    WHEN reasons LIKE '%lies below the published%' THEN 'promotion'
    WHEN reasons LIKE '%< min_validation_accuracy%' THEN 'validation'
    WHEN reasons LIKE '%< min_consistency%' THEN 'consistency'
    ELSE 'answers' END;
UPDATE user_state SET active_accuracy = (
    SELECT json_extract(v.report, '$.validation_accuracy') FROM model_versions v
    WHERE v.user_id = user_state.user_id AND v.version = user_state.active_version)
WHERE active_version IS NOT NULL;

-- Each user's last 100 gate runs, those that trained nothing included, numbered per user
-- from 1: the history a user's page charts. Erasing the user deletes them.
CREATE TABLE gate_verdicts (
    user_id             TEXT NOT NULL REFERENCES users(user_id) ON DELETE CASCADE,
    run                 INTEGER NOT NULL,
    evaluated_at        TEXT NOT NULL,
    verdict             TEXT NOT NULL,
    step                TEXT NOT NULL,
    reasons             TEXT NOT NULL,  -- JSON array of strings
    feedback_events     INTEGER NOT NULL,
    consistency_ratio   REAL,
    span                TEXT,           -- JSON, learn::span::TrainingSpan
    train_accuracy      REAL,           -- of the candidate, when one was trained
    validation_accuracy REAL,
    version             INTEGER,        -- the candidate's version, when one was trained
    published           INTEGER NOT NULL CHECK (published IN (0, 1)),
    PRIMARY KEY (user_id, run)
) STRICT;
