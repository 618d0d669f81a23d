//! Tests of the true camera against the metrology that measures it.
