"""What an engine hands the pipeline: the contract both engines (fit/engine.py and
inference.py) return, so that pipeline.py reads fields, not dict keys. Imports nothing of the
core: it sits beside the engines, above the stages whose results it carries."""

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

Baker = Callable[[object], np.ndarray]
"""mesh (geometry.mesh.Mesh with UVs) -> (S, S, 3) uint8 texture."""


@dataclass
class EngineResult:
    """One reconstruction's geometry.

    vertices (n, 3) float64 world (Z up), faces (m, 3) int64 counter-clockwise seen from outside;
    timings {stage: seconds} (protocol.RECONSTRUCT_STAGES names); warnings [str] for report.json;
    bake_albedo and bake_normal_map: optional Bakers for engines whose own fields colour the
    surface (None: the pipeline bakes from the views); views: the view set as the engine
    registered and colour-corrected it, which the pipeline then bakes from (None: the input's).
    """

    vertices: np.ndarray
    faces: np.ndarray
    timings: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    bake_albedo: Optional[Baker] = None
    bake_normal_map: Optional[Baker] = None
    views: Optional[object] = None
