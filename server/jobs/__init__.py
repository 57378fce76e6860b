"""The jobs domain: ``/jobs``, from a request to a queued job, and its result files."""
