-- Per-task cell addresses (issue 19). Applied migrations are never edited.

-- The scene pack a cell is addressed with (its `description.scene_pack`: the task's own hash,
-- the whole pack's for cells of earlier versions, or `unknown-pack`), as a column, so a claim
-- filters on it without parsing every candidate cell's JSON.
ALTER TABLE cells ADD COLUMN scene_pack TEXT;
UPDATE cells SET scene_pack = json_extract(description, '$.scene_pack');

-- Facts about the store itself, one row per key.
--
-- `readdressed/<pack hash>`: `serve` re-addressed the cells made under that whole pack's hash with
-- their tasks' own hashes (value: JSON {cells, kept, at_ms}); it runs once per pack hash.
CREATE TABLE store_meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
) WITHOUT ROWID;
