-- Facts about the store itself, one row per key (issue 19). Applied migrations are never edited.
--
-- `readdressed/<pack hash>`: `serve` re-addressed the cells made under that whole pack's hash with
-- their tasks' own hashes (value: JSON {cells, kept, at_ms}); it runs once per pack hash.
CREATE TABLE store_meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
) WITHOUT ROWID;
