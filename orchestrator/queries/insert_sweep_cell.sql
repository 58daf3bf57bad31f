INSERT OR IGNORE INTO sweep_cells (sweep_id, cell_pk) VALUES (?1, ?2)
