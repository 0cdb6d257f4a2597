"""The 3D scene of the operator application (viser), served through the app.

:func:`install_scene` adds it to an app made by :func:`app.main.create_app`; a page embeds
it as ``<iframe src="/scene/path/3/">`` (or ``/scene/?path=3``, which redirects there).
What is drawn, how the proxy authenticates and what edits do: docs/scene.md.
"""

from web.scene.edits import Focus, Viewer
from web.scene.proxy import install_scene, router
from web.scene.server import SceneServer

__all__ = ["Focus", "SceneServer", "Viewer", "install_scene", "router"]
