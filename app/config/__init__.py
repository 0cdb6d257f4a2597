"""Configuration: the service's settings (:mod:`app.config.settings`, environment and
``.env``) and the cell files that describe a robot cell (:mod:`app.config.cell`, TOML)."""
