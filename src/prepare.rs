//! prepare (stub).
