-- {cols} and {group} are filled from a fixed list of cell columns (api Axis), never from input.
-- Parts are summed per cell first, so the last column can average the cells' own rates (each
-- cell weighted once, as the study's tables average; under a stopping rule cells stop at
-- different counts, and the pooled rate would weight the long-running ones more).
SELECT {cols} COALESCE(SUM(p.n), 0), COALESCE(SUM(p.successes), 0), COALESCE(SUM(p.infra), 0),
       AVG(CASE WHEN p.n > 0 THEN 1.0 * p.successes / p.n END)
FROM (SELECT cell_pk, SUM(n) AS n, SUM(successes) AS successes, SUM(infra) AS infra
      FROM parts GROUP BY cell_pk) p
JOIN cells c ON c.pk = p.cell_pk
{group}
