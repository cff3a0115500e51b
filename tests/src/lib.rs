//! End-to-end tests of the Apache head live in `tests/`; this library is empty on purpose.
