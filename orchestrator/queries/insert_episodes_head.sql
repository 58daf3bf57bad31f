-- Many episodes in one statement: the scheduler appends one `(?, ... 15 ...)` group per row and
-- `RETURNING cell_pk, episode`. UNIQUE (cell_pk, episode) makes a row for an episode already
-- recorded (earlier, or earlier in the same statement) a no-op; RETURNING lists only the rows
-- actually inserted.
INSERT OR IGNORE INTO episodes
    (cell_pk, episode, outcome, steps, wall_time_s, job_id, lease_id, worker_id, scene_pack,
     mujoco_version, backbone, calibrator, calibrator_checkpoint, metrics, recorded_at)
VALUES
