"""Fails if floating point creeps into the phone's hot paths (filter, map, vision-to-polar, fixed point).

Static: an AST scan of the hot functions for float literals, true division, float(), math.*, and numpy float
functions/dtypes. Runtime: the state arrays and results keep integer dtypes through a full predict/update/observe.
Start-up code (table building in __init__, bau_from_rad, ...) may use floats and is not scanned.
"""

import ast
import inspect
import math
import textwrap
import types

import numpy as np

from phone_app import faces, fixedpoint, localization, recency_map, vision
from world import render

HOT = {
    localization: ["ParticleFilter.predict", "ParticleFilter.update", "ParticleFilter._track_health",
                   "ParticleFilter._recover", "ParticleFilter.neff", "ParticleFilter._select",
                   "ParticleFilter._resample_if_needed", "ParticleFilter.estimate", "ParticleFilter._best_cluster",
                   "ParticleFilter.resize", "DeadReckoning.predict", "ParticleFilter.spread_mm",
                   "ParticleFilter.heading_spread_bau", "ParticleFilter.cell_agreement_q8",
                   "ParticleFilter.confident", "ParticleFilter._sighting_scores", "_gauss_q8",
                   "_box_distance2", "_product_update", "_border_distance",
                   "_normalise", "_weighted_pose"],
    recency_map: ["RecencyMap.observe", "RecencyMap.merge_cell", "RecencyMap.cell_of_mm", "RecencyMap.cell_centre_mm",
                  "RecencyMap._mark_seen", "RecencyMap.occupied", "RecencyMap.face_cell", "segment_hits_circles"],
    vision: ["Vision.process", "Vision.masks", "Vision._certainty", "Vision._forward", "Vision._bottoms",
             "Vision._sharpness_q8", "Vision._blob_stats", "classify_motion"],
    faces: ["find_faces", "_runs", "_split_at_corner", "_fit", "quarter_turn_residual"],
    fixedpoint: ["sin_q14", "cos_q14", "atan2_bau", "isqrt_array", "mul_q14", "polar_to_xy_mm", "wrap_bau",
                 "wrap_bau_signed", "IntRng._step", "IntRng.u32", "IntRng.below", "IntRng.normal"],
}
NUMPY_FLOAT = {"float16", "float32", "float64", "floating", "double", "sqrt", "sin", "cos", "tan", "arctan",
               "arctan2", "exp", "log", "mean", "std", "var", "divide", "true_divide", "round", "around", "hypot",
               "interp", "linspace", "average"}


def float_uses(source: str) -> list[str]:
    tree = ast.parse(textwrap.dedent(source))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, float):
            found.append(f"float literal {node.value!r} (line {node.lineno})")
        elif isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.Div):
            found.append(f"true division '/' (line {node.lineno})")
        elif isinstance(node, ast.Name) and node.id == "float":
            found.append(f"float (line {node.lineno})")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if node.value.id == "math":
                found.append(f"math.{node.attr} (line {node.lineno})")
            if node.value.id in ("np", "numpy") and node.attr in NUMPY_FLOAT:
                found.append(f"np.{node.attr} (line {node.lineno})")
    return found


def resolve(module, dotted: str):
    obj = module
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def test_hot_functions_have_no_floating_point():
    problems = []
    for module, names in HOT.items():
        for name in names:
            src = inspect.getsource(resolve(module, name))
            problems += [f"{module.__name__}.{name}: {p}" for p in float_uses(src)]
    assert problems == []


def test_scanner_catches_float_creep():
    bad = "def f(x):\n    y = x / 2\n    z = 0.5 * x\n    return math.sqrt(np.sqrt(float(y + z)))\n"
    found = float_uses(bad)
    assert len(found) == 5, found


def test_runtime_dtypes_stay_integer():
    g = np.zeros((16, 16), np.uint8)
    g[2:14, 9] = render.WALL
    g[4, 4] = render.GATE
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    frame = render.render(arena, (1.0, 2.0, 0.32, 0.2, math.radians(20), 0.01), [], np.random.default_rng(0), 0.3)
    res = vision.Vision(render.DEFAULT_CAMERA).process(frame)
    assert res.detections and res.free_rays is not None
    m = recency_map.RecencyMap(16, 16, 250)
    pf = localization.ParticleFilter(50, (1000, 2000, fixedpoint.bau_from_deg(11)), seed=1)
    for _ in range(3):
        pf.predict("forward", 1)
        pf.update(res, m)
        est = pf.estimate()
        m.observe(est, res)
    assert all(type(v) is int for v in est)
    for arr in (pf.x, pf.y, pf.th, pf.w):
        assert arr.dtype.kind == "i"
    assert m.grid.dtype == np.uint8 and m.seen.dtype == np.uint8
    assert m.occupied().any()
