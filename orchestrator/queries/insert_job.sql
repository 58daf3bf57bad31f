INSERT INTO jobs (cell_pk, first_episode, episode_count, state) VALUES (?1, ?2, ?3, 'queued')
