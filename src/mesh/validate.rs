//! Input validation (stub).
