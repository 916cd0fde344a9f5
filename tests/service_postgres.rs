//! The service suite (tests/service/) again, with the same test code, on
//! PostgreSQL: the harness gives each test a fresh database on the server of
//! `FAUNA_TEST_POSTGRES` (see tests/service/harness.rs: `fresh_db`).

#[path = "service/main.rs"]
mod service;

#[cfg(all(feature = "service", feature = "tetgen"))]
#[path = "service_postgres/processes.rs"]
mod processes;
