) AS d
WHERE jobs.id = d.column1
RETURNING jobs.id, jobs.done_mask, jobs.episode_count
