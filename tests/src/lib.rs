//! End-to-end tests over real Zenoh sessions arrive with the service.
