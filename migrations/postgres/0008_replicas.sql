-- Several processes on one database.
-- The changes every process's serving path must apply (a published model, a new population
-- model, an erased user, changed demonstrations), numbered in commit order: each process
-- polls the rows above the last one it applied. The numbers come from meta's change_seq,
-- whose row a writing transaction holds from its increment to its commit, so they commit in
-- order (an identity column would not). Rows are deleted after ten minutes (an erased user's
-- id with them), and a process that fell further behind reloads every model instead.
CREATE TABLE change_log (
    seq     BIGINT PRIMARY KEY,
    kind    TEXT NOT NULL CHECK (kind IN ('published', 'population', 'erased', 'demonstrations')),
    user_id TEXT COLLATE "C",
    version BIGINT,
    at_ms   BIGINT NOT NULL
);
CREATE INDEX change_log_by_time ON change_log (at_ms);
INSERT INTO meta (key, value) VALUES ('change_seq', 0);

-- Who retrains a user now: a lease with an owner, an expiry on the database's clock and a
-- generation that every claim moves on; a gate run is recorded only under the generation it
-- claimed, so a worker whose lease ran out cannot overwrite a newer model.
CREATE TABLE retrain_leases (
    user_id    TEXT COLLATE "C" PRIMARY KEY REFERENCES users(user_id) ON DELETE CASCADE,
    owner      TEXT NOT NULL,
    generation BIGINT NOT NULL,
    expires_ms BIGINT NOT NULL
);

-- The same for the population model, which one worker at a time trains.
CREATE TABLE population_lease (
    id         BIGINT PRIMARY KEY CHECK (id = 1),
    owner      TEXT NOT NULL,
    generation BIGINT NOT NULL,
    expires_ms BIGINT NOT NULL
);
INSERT INTO population_lease (id, owner, generation, expires_ms) VALUES (1, '', 0, 0);
