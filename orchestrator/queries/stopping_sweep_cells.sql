-- Every cell of sweep ?1 (pks).
SELECT cell_pk FROM sweep_cells WHERE sweep_id = ?1 ORDER BY cell_pk
