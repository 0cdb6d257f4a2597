"""Browser UI (templates, static files) and the viser 3D scene. Empty until the service exists."""
