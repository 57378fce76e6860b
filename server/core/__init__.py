"""What every room of the service shares; imports only lasst and third-party packages."""
