"""What every domain of the service shares; imports only lasst and third-party packages."""
