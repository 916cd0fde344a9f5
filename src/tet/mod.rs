//! tet mesh (stub).
