-- The retrain marks' due-time indexes, as on SQLite (the table goes in migration 0004).
CREATE INDEX retrain_marks_by_last ON retrain_marks (last_ms) WHERE retry_at_ms = 0;
CREATE INDEX retrain_marks_by_first ON retrain_marks (first_ms) WHERE retry_at_ms = 0;
CREATE INDEX retrain_marks_retrying ON retrain_marks (retry_at_ms) WHERE retry_at_ms > 0;
