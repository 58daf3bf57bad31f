) AS d
WHERE cells.pk = d.column1
