-- Many jobs in one statement: the scheduler appends one `(?, ?, ?, 'queued')` group per job.
INSERT INTO jobs (cell_pk, first_episode, episode_count, state) VALUES
