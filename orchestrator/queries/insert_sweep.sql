INSERT INTO sweeps (name, spec, scene_pack, episodes, state, skipped, created_at, updated_at)
VALUES (?1, ?2, ?3, ?4, 'running', ?5, ?6, ?6)
RETURNING id
