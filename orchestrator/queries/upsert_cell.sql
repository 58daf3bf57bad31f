-- The no-op update makes RETURNING give the existing row when the cell is already known; its
-- `planned` is how far its jobs already reach (sweeps always ask for episodes [0, n), so a
-- cell's jobs cover a prefix and new jobs start at `planned`).
INSERT INTO cells (id, suite, task, fault, fault_kind, joint, level, backbone, calibrator, description,
                   release_at, scene_pack)
VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)
ON CONFLICT (id) DO UPDATE SET id = excluded.id
RETURNING pk, planned
