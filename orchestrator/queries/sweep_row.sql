SELECT id, name, state, episodes, scene_pack, created_at, updated_at,
       (SELECT COUNT(*) FROM sweep_cells WHERE sweep_id = sweeps.id)
FROM sweeps WHERE id = ?1
