-- The fleet-wide exploration switch (`PUT /v1/exploration`): 1 while `explore: true` may
-- explore, 0 when an admin switched exploration off. Every process polls it.
INSERT INTO meta (key, value) VALUES ('exploration_enabled', 1);
