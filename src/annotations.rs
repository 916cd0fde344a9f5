//! annotations.json (stub).
