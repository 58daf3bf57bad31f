-- A success or task failure of backbone ?1 resets its count of consecutive infrastructure errors
-- (a paused backbone's row stays as it is until `resume`).
UPDATE backbone_health SET consecutive_failures = 0
WHERE backbone = ?1 AND consecutive_failures > 0 AND paused_at IS NULL
