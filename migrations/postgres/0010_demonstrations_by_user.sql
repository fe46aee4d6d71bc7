-- A user's demonstrations in the order they were stored: the evaluation reads 200 users' in
-- (user_id, seq) order, which the (user_id, event_id) index cannot give without a sort.
CREATE INDEX demonstrations_by_user ON demonstrations (user_id, seq);
