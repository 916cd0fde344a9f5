//! Weak-perspective camera (stub).
