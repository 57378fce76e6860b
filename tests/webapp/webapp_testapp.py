"""The app the web-app tests serve: the service's app with the web app mounted on it (what the
composition root will do)."""
from server.app import app

import webapp

webapp.mount(app)
