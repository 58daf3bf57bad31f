-- The study's range fault (issue 15). Applied migrations are never edited.
--
-- `range:jK:R` now narrows the joint's limits and changes nothing else, as the study defines it.
-- Until this version it also made the narrowed limit as stiff as a lock's, which is the fault kind
-- `range-stiff` now. Every cell recorded under `range` ran with that stiff limit, so it becomes a
-- `range-stiff` cell here: its fault string, kind and description. Its id is the SHA-256 of its
-- description (`CellDescription::canonical`), which SQL cannot compute: `Store::open` recomputes the
-- ids of the `range-stiff` cells right after this migration, before anything reads the store, and
-- then deletes the `pending/range-stiff-ids` key this file leaves in `store_meta`. A cell keeps its
-- pk, so its jobs, episodes and sweeps follow it.
UPDATE cells SET
    fault = 'range-stiff:' || substr(fault, 7),
    fault_kind = 'range-stiff',
    description = json_set(description, '$.fault', 'range-stiff:' || substr(fault, 7))
WHERE fault_kind = 'range';

INSERT INTO store_meta (key, value) VALUES ('pending/range-stiff-ids', '{}');
