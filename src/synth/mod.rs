//! synthetic animal (stub).
