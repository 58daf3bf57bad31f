-- UNIQUE (lease_id, episode): a retransmitted error report is logged once.
INSERT OR IGNORE INTO infra_errors
    (cell_pk, episode, reason, steps, wall_time_s, job_id, lease_id, worker_id, scene_pack,
     mujoco_version, backbone, calibrator, calibrator_checkpoint, metrics, recorded_at)
VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)
