-- Lets the worker find the next due retrain with a few index seeks instead of a scan of
-- every mark. A mark is due at max(min(last_ms + debounce, first_ms + max_delay), retry_at_ms):
-- among marks without a retry time the earliest is the one with the smallest last_ms or the
-- one with the smallest first_ms; marks waiting for a retry (failures, rare) are few.
CREATE INDEX retrain_marks_by_last ON retrain_marks (last_ms) WHERE retry_at_ms = 0;
CREATE INDEX retrain_marks_by_first ON retrain_marks (first_ms) WHERE retry_at_ms = 0;
CREATE INDEX retrain_marks_retrying ON retrain_marks (retry_at_ms) WHERE retry_at_ms > 0;
