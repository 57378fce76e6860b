"""``/shares``: read-only links to a job or an experiment, and ``/shared/{token}``: what a link
opens, for someone not signed in."""
