"""The browser application: server-rendered pages (Jinja2) with small scripts, served by
``polishcell serve`` from the machine itself (no CDN: a cell PC is often offline)."""
