"""Plants, scenarios, the simulated sensor and pre-collected datasets."""
