-- `resume` of sweep ?1: its backbones (the spec's `backbones`) are no longer paused and their
-- failure counts start again.
DELETE FROM backbone_health
WHERE backbone IN (SELECT value FROM json_each((SELECT json_extract(spec, '$.backbones')
                                                  FROM sweeps WHERE id = ?1)))
