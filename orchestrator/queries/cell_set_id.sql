-- Gives cell ?1 the address ?2 (its description changed under it; the pk stays).
UPDATE cells SET id = ?2 WHERE pk = ?1
