-- One backbone's reports of one batch: ?2 infrastructure errors after the batch's last success or
-- task failure (?3 = 1 when there was one, which resets the count), the last error's reason ?4,
-- at ?5; paused once the count reaches ?6 (0 = never). A paused backbone's row stays as it is.
INSERT INTO backbone_health (backbone, consecutive_failures, last_reason, last_failure_at, paused_at)
VALUES (?1, ?2, ?4, CASE WHEN ?2 > 0 THEN ?5 END, CASE WHEN ?6 > 0 AND ?2 >= ?6 THEN ?5 END)
ON CONFLICT (backbone) DO UPDATE SET
    consecutive_failures = CASE WHEN ?3 THEN 0 ELSE consecutive_failures END + ?2,
    last_reason = COALESCE(?4, last_reason),
    last_failure_at = CASE WHEN ?2 > 0 THEN ?5 ELSE last_failure_at END,
    paused_at = CASE
        WHEN ?6 > 0 AND CASE WHEN ?3 THEN 0 ELSE consecutive_failures END + ?2 >= ?6 THEN ?5
    END
WHERE backbone_health.paused_at IS NULL
