"""The health domain: ``GET /healthz``."""
