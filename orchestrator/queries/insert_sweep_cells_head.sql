-- Many sweep cells in one statement: the scheduler appends one `(?, ?)` group per cell.
INSERT OR IGNORE INTO sweep_cells (sweep_id, cell_pk) VALUES
