-- Gives cell ?1 the address ?2 and the description ?3, unless another cell already has that
-- address (then it keeps its own). The pk is unchanged, so its jobs, episodes and sweeps follow.
UPDATE cells SET id = ?2, description = ?3
WHERE pk = ?1 AND NOT EXISTS (SELECT 1 FROM cells WHERE id = ?2)
