-- Learners beside the paper's network.
-- The propensity a feedback event's decision was logged with; NULL when unknown.
ALTER TABLE feedback ADD COLUMN logged_propensity DOUBLE PRECISION;
-- Which learner trained each model.
ALTER TABLE model_versions ADD COLUMN learner TEXT NOT NULL DEFAULT 'paper';
ALTER TABLE population_versions ADD COLUMN learner TEXT NOT NULL DEFAULT 'paper';
-- The span of the user's events the latest gate run judged (JSON, learn::span::TrainingSpan).
ALTER TABLE user_state ADD COLUMN span TEXT;
