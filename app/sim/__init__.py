"""The offline simulation: a scenario's job run by the worker's own loop on the simulated cell,
in virtual time (:mod:`app.sim.runner`)."""
