-- Gives cell ?1 the address ?2, the description ?3 and the scene pack ?4, unless another cell
-- already has that address (then it keeps its own). The pk is unchanged, so its jobs, episodes
-- and sweeps follow.
UPDATE cells SET id = ?2, description = ?3, scene_pack = ?4
WHERE pk = ?1 AND NOT EXISTS (SELECT 1 FROM cells WHERE id = ?2)
