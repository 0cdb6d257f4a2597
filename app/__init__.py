"""The polishcell application: the command line (:mod:`.cli`), the service and its API
(:mod:`.main`, :mod:`.api`, :mod:`.services`), the real-time worker (:mod:`.worker`) and the
3D scene (:mod:`.scene`); the pages are in ``web``."""
