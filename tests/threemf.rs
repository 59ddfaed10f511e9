//! Integration tests: threemf.
