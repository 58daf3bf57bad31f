-- Dashboard and the study's analyses (issue 8). Applied migrations are never edited.

-- Fault accumulation: the control step a cell's fault is released at (its schedule `@0..N`, made
-- from a spec's `release_at`); NULL for a fault that lasts the whole episode, which every cell
-- made before this migration has (specs could not schedule faults then).
ALTER TABLE cells ADD COLUMN release_at INTEGER;

-- When a worker's Zenoh liveliness token disappeared (Unix ms); it counts as connected again once
-- it is seen after that. NULL: never left, or a worker on the HTTP protocol (no liveliness).
ALTER TABLE workers ADD COLUMN left_at INTEGER;

-- Throughput (a sweep's and a worker's episodes per second over the last minute) reads only the
-- window's rows, however many episodes the store holds.
CREATE INDEX episodes_by_time ON episodes(recorded_at);
