-- Learners beside the paper's network.
-- The propensity a feedback event's decision was logged with, which the logistic learners
-- weight by (1/p, clipped). NULL when unknown: feedback given as context and action, and
-- every event stored before this column (its `propensity` was not meant as a weight).
ALTER TABLE feedback ADD COLUMN logged_propensity REAL;
-- Which learner trained each model; `policy` holds that learner's parameters in its own
-- form. Rows from before are the paper's network.
ALTER TABLE model_versions ADD COLUMN learner TEXT NOT NULL DEFAULT 'paper';
ALTER TABLE population_versions ADD COLUMN learner TEXT NOT NULL DEFAULT 'paper';
-- The span of the user's events the latest gate run judged (JSON, learn::span::TrainingSpan):
-- the recent events when the user's tastes changed, else the whole history.
ALTER TABLE user_state ADD COLUMN span TEXT;
