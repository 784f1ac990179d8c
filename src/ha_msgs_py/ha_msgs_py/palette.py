"""One colour per slot index, shared by every picture of slots: perception's slot-mask overlay
(``ha_perception.overlay``) and the planner's markers (``ha_planner.markers``), so that slot k
has the same colour in both."""
from __future__ import annotations

import numpy as np

__all__ = ["PALETTE"]

#: RGB 0-255 per slot index, repeating after 12
PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200],
                    [245, 130, 48], [145, 30, 180], [70, 240, 240], [240, 50, 230],
                    [210, 245, 60], [250, 190, 212], [0, 128, 128], [170, 110, 40]], np.uint8)

