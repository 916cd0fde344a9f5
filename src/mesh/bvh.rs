//! Bounding-volume hierarchy (stub).
