-- Retraining follows the feedback log instead of a table of marks (see the SQLite migration
-- of the same number): a user waits for a retrain exactly when it has feedback above its
-- user_state.trained_through, and the worker rebuilds its schedule after a restart from the
-- events above retrain_watermark.
INSERT INTO meta (key, value) VALUES ('retrain_watermark', COALESCE(
    (SELECT MIN(COALESCE(s.trained_through, 0))
     FROM retrain_marks m LEFT JOIN user_state s USING (user_id)),
    (SELECT MAX(seq) FROM feedback),
    0));
DROP TABLE retrain_marks;
