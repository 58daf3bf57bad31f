-- After a launch, every cell of sweep ?1 has jobs for episodes [0, ?2).
UPDATE cells SET planned = MAX(planned, ?2)
WHERE pk IN (SELECT cell_pk FROM sweep_cells WHERE sweep_id = ?1)
