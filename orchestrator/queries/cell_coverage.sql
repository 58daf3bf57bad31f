-- Sweeps always ask for episodes [0, n), so a cell's jobs cover a prefix: new jobs start at its end.
SELECT COALESCE(MAX(first_episode + episode_count), 0) FROM jobs WHERE cell_pk = ?1
