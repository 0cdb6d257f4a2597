"""The ``polishcell`` command line: one module per subcommand, :mod:`app.cli.main` joins them.

Bad input raises :class:`app.cli.errors.UsageError`; :func:`app.cli.main.main` prints it as
one line on stderr and exits with status 2.
"""
