//! Integration tests: curve.
