//! faultgrid orchestrator (see issue 3): sweep expansion, SQLite store, HTTP API.
