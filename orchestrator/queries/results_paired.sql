-- Sweep ?1's faulted episodes paired with their fault-free twin's episode of the same init state
-- (same task, backbone, calibrator and scene pack; both within the sweep's bound for their cell),
-- grouped as the results table is: pairs, both solved, only the fault-free one, only the faulted
-- one. {cols} and {group} are filled as in results_tail.sql.
WITH s AS (SELECT episodes AS e FROM sweeps WHERE id = ?1),
sc AS (
    SELECT x.cell_pk AS pk, COALESCE(x.stopped_n, s.e) AS e FROM sweep_cells x, s
    WHERE x.sweep_id = ?1
),
pairs AS (
    SELECT g.cell_pk AS cell_pk, f.outcome = 'success' AS a, g.outcome = 'success' AS b
    FROM sc JOIN cells c ON c.pk = sc.pk AND c.fault_kind != 'none'
    JOIN cells t ON t.task = c.task AND t.backbone = c.backbone AND t.calibrator = c.calibrator
        AND t.fault_kind = 'none' AND t.scene_pack IS c.scene_pack
    JOIN sc tw ON tw.pk = t.pk
    JOIN episodes g ON g.cell_pk = c.pk AND g.episode < sc.e
    JOIN episodes f ON f.cell_pk = t.pk AND f.episode = g.episode AND f.episode < tw.e
)
SELECT {cols} COUNT(*), COALESCE(SUM(p.a AND p.b), 0), COALESCE(SUM(p.a AND NOT p.b), 0),
       COALESCE(SUM(p.b AND NOT p.a), 0)
FROM pairs p JOIN cells c ON c.pk = p.cell_pk
{group}
