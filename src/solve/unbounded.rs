//! The `unbounded` solve (stub).
