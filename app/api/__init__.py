"""The HTTP API: one router per resource, mounted by :func:`app.main.create_app`."""
