-- Recorded episodes (issue 18). Applied migrations are never edited.
--
-- `media`: one row per stored piece of media, content-addressed by the SHA-256 of its bytes;
-- the bytes live in the orchestrator's media directory (`<db>.media/`, one file per address),
-- where `GET /api/media/{sha256}` serves them. `episode_media`: which recorded episode a piece
-- belongs to (an episode has at most one video and one trace). Rows are written in the report
-- transaction that records the episode, and only for media already stored, so a link never
-- points at nothing.
CREATE TABLE media (
    sha256      TEXT    PRIMARY KEY,
    kind        TEXT    NOT NULL CHECK (kind IN ('video', 'trace')),
    bytes       INTEGER NOT NULL,
    created_at  INTEGER NOT NULL
);

CREATE TABLE episode_media (
    cell_pk  INTEGER NOT NULL REFERENCES cells(pk),
    episode  INTEGER NOT NULL,
    kind     TEXT    NOT NULL CHECK (kind IN ('video', 'trace')),
    sha256   TEXT    NOT NULL REFERENCES media(sha256),
    frames   INTEGER NOT NULL,
    stride   INTEGER NOT NULL,
    PRIMARY KEY (cell_pk, episode, kind)
);
