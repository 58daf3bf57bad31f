-- {cols} and {group} are filled from a fixed list of cell columns (api Axis), never from input.
SELECT {cols} COALESCE(SUM(p.n), 0), COALESCE(SUM(p.successes), 0), COALESCE(SUM(p.infra), 0)
FROM parts p JOIN cells c ON c.pk = p.cell_pk
{group}
