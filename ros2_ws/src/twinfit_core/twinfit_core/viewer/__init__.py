"""``twinfit view``: a plan or a bag in the browser (viser), with the collision model's cell.

- :mod:`~twinfit_core.viewer.source`: what to show (plan file, stored plan id, bag) -> :class:`ViewSource`
- :mod:`~twinfit_core.viewer.model`: :class:`ViewerModel`, the scene and the timeline without a browser
  (poses of every body, phase, clearance and closest pair at a time)
- :mod:`~twinfit_core.viewer.app`: the thin viser layer (scene nodes, timeline controls, clearance plot)
"""

from twinfit_core.viewer.model import ViewerModel, model_from_source
from twinfit_core.viewer.source import ViewSource, load_source

__all__ = ["ViewSource", "ViewerModel", "load_source", "model_from_source"]
