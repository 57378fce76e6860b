"""The scenes domain: ``/scenes``, uploading and reading labelled scenes."""
