"""The scenes room: ``/scenes``, uploading and reading labelled rooms."""
