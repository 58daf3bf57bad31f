-- Sweep ?1's looks at cell ?2 reached ?3; ?4..?6 set when one of them stopped it.
UPDATE sweep_cells SET looked_n = ?3, stopped_n = ?4, stop_reason = ?5, stop_detail = ?6
WHERE sweep_id = ?1 AND cell_pk = ?2
