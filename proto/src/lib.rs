//! fleetdiag.v1 wire schema. The schema and its prost types arrive with the
//! service; this crate is the place they will live.
