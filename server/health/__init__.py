"""The health room: ``GET /healthz``."""
