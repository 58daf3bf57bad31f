-- The backbones of sweep ?1 (the spec's `backbones`) that are paused.
SELECT h.backbone, h.paused_at, h.consecutive_failures, COALESCE(h.last_reason, '')
FROM backbone_health h
WHERE h.paused_at IS NOT NULL
  AND h.backbone IN (SELECT value FROM json_each((SELECT json_extract(spec, '$.backbones')
                                                    FROM sweeps WHERE id = ?1)))
ORDER BY h.backbone
