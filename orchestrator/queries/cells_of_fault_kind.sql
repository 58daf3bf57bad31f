-- Cells whose fault is of kind ?1, with their descriptions.
SELECT pk, description FROM cells WHERE fault_kind = ?1 ORDER BY pk
