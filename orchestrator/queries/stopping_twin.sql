-- Where sweep ?1 stopped cell ?2 (NULL: open).
SELECT stopped_n FROM sweep_cells WHERE sweep_id = ?1 AND cell_pk = ?2
