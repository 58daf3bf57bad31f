-- Adaptive stopping (issue 17). Applied migrations are never edited.
--
-- Per (sweep, cell): how far the sweep's stopping rule has looked at the cell's recorded prefix,
-- and, once a look settled it, where and why it stopped. A stopped cell's episodes for this sweep
-- are [0, stopped_n): its results, its episode pages and its claims end there, for this sweep
-- only (another sweep sharing the cell keeps its own count). Sweeps with a plain episode count
-- never set these: their cells stay open, as every cell of an earlier version does.
ALTER TABLE sweep_cells ADD COLUMN looked_n INTEGER NOT NULL DEFAULT 0;
ALTER TABLE sweep_cells ADD COLUMN stopped_n INTEGER;   -- NULL: open
ALTER TABLE sweep_cells ADD COLUMN stop_reason TEXT
    CHECK (stop_reason IN ('precision', 'worse', 'better', 'within', 'max'));
ALTER TABLE sweep_cells ADD COLUMN stop_detail TEXT;    -- schemas::sweep::Stop as JSON

-- A faulted cell's fault-free twin (same task, backbone, calibrator and scene pack) and a
-- fault-free cell's faulted siblings, found without scanning a sweep's cells.
CREATE INDEX cells_by_task ON cells(task, backbone, calibrator, fault_kind);
