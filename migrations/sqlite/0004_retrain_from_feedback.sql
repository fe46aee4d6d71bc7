-- Retraining follows the feedback log instead of a table of marks. A user is waiting for a
-- retrain exactly when it has feedback above its user_state.trained_through (the seq its
-- latest gate run covered); the event's own row, stored in the event's transaction, is the
-- mark, and its received_at gives the debounce. The worker keeps the schedule in memory and
-- rebuilds it after a restart from the events above retrain_watermark: every event at or
-- below it has been trained on. A mark row per event cost the append a random B-tree leaf and
-- four index entries (≈ 27 % of feedback throughput, see the README's Performance section).
--
-- The watermark starts below every marked user's untrained events: a marked user's events
-- above its trained_through are the untrained ones, and an unmarked user's are all trained.
INSERT INTO meta (key, value) VALUES ('retrain_watermark', COALESCE(
    (SELECT MIN(COALESCE(s.trained_through, 0))
     FROM retrain_marks m LEFT JOIN user_state s USING (user_id)),
    (SELECT MAX(seq) FROM feedback),
    0));
DROP TABLE retrain_marks;
