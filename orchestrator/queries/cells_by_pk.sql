-- ?1: JSON array of cell pks.
SELECT pk, id, description FROM cells WHERE pk IN (SELECT value FROM json_each(?1))
