"""Drawing for people: figures and documents from plain data, never from the database.

- :mod:`app.render.plots`: a job's telemetry plots (force, deviation from the plan, speed, the
  TCP path in 3D), one set of functions for ``polishcell simulate``'s PNGs and a served job's
  report (SVG, PDF pages);
- :mod:`app.render.pdf`: the report's PDF, from the mapping :mod:`app.services.reports` builds;
- :mod:`app.render.text`: numbers and times as the page and the PDF print them.

matplotlib is imported here and nowhere else (Agg, no pyplot, so no global figure state);
callers import :mod:`~app.render.plots` and :mod:`~app.render.pdf` when they first draw, so a
process that never draws never loads it. Nothing here imports :mod:`app.services`: the
services gather, these modules draw.
"""

#: The plots of a job, by name: the report's routes and the PDF's pages (:mod:`app.render.plots`).
PLOTS = ("force", "position", "speed", "path3d")
#: The phases in which the tool presses on the part: the 3D path is coloured by the force
#: error in them.
CONTACT_PHASES = ("contact", "ramp", "polish")
