UPDATE jobs SET done_mask = done_mask | ?2, recorded = recorded + ?3, successes = successes + ?4,
                infra_errors = infra_errors + ?5
WHERE id = ?1
RETURNING done_mask, episode_count
