"""The camera layout of Zero123++ v1.2 and of the evaluation views (stdlib only: the add-on
imports it to place its cameras, so that both sides share one definition).

Conventions (DESIGN.md): world is Blender's (Z up, metres); a camera looks down its local -Z with
+Y up; matrices are camera-to-world, row-major nested lists ``[[r00, r01, r02, tx], ...]``.
Azimuth turns around world Z from +X towards +Y; elevation is above the XY plane.
"""

import math

from .options import RESOLUTION  # noqa: F401  (layout.RESOLUTION: one definition, in options)

AZIMUTHS_DEG = (30.0, 90.0, 150.0, 210.0, 270.0, 330.0)
ELEVATIONS_DEG = (20.0, -10.0, 20.0, -10.0, 20.0, -10.0)
FOV_DEG = 30.0
DISTANCE = 2.0
# The object fits in a sphere of this radius around the look-at point at DISTANCE.
OBJECT_RADIUS = 0.5
# World units across an orthographic view of that object: the width orthographic generators
# frame it with (Wonder3D's 256 / 192 = 1.33, Era3D's 512 / 420 = 1.22), with a margin.
ORTHO_SCALE = 1.35


def _normalize(v):
    n = math.sqrt(sum(c * c for c in v))
    return [c / n for c in v]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    """Camera-to-world 4x4 (nested lists) of a camera at `eye` looking at `target`."""
    back = _normalize([e - t for e, t in zip(eye, target)])  # camera +Z points away from target
    right = _cross(up, back)
    if sum(c * c for c in right) < 1e-12:  # looking straight up or down: any right will do
        right = _cross((0.0, 1.0, 0.0), back)
    right = _normalize(right)
    cam_up = _cross(back, right)
    return [
        [right[0], cam_up[0], back[0], eye[0]],
        [right[1], cam_up[1], back[1], eye[1]],
        [right[2], cam_up[2], back[2], eye[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]


def orbit_position(azimuth_deg, elevation_deg, distance, center=(0.0, 0.0, 0.0)):
    """World position of a camera on a sphere of `distance` around `center`."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return [
        center[0] + distance * math.cos(el) * math.cos(az),
        center[1] + distance * math.cos(el) * math.sin(az),
        center[2] + distance * math.sin(el),
    ]


def orbit_cameras(azimuths_deg, elevations_deg, distance=DISTANCE, center=(0.0, 0.0, 0.0)):
    """Camera-to-world matrices of cameras orbiting `center`, all looking at it."""
    return [look_at(orbit_position(a, e, distance, center), center)
            for a, e in zip(azimuths_deg, elevations_deg)]


def standard_cameras(distance=DISTANCE, center=(0.0, 0.0, 0.0), azimuth_offset_deg=0.0):
    """The six Zero123++ v1.2 cameras (row-major tile order of its grid)."""
    return orbit_cameras([a + azimuth_offset_deg for a in AZIMUTHS_DEG], ELEVATIONS_DEG,
                         distance, center)


# The view counts the add-on offers for rendered input. 6 is the paper's layout; 12 adds six views
# between its azimuths, higher and lower (+45 / -30 degrees), that see into tops and undersides;
# 24 adds twelve more, halfway between those azimuths, on rings at +70, +5 and -50 degrees, which
# reach into hollows and through openings that six views cannot see.
VIEW_COUNTS = (6, 12, 24)
EXTRA_12_ELEVATIONS_DEG = (45.0, -30.0)
EXTRA_24_ELEVATIONS_DEG = (70.0, 5.0, -50.0)


def view_cameras(count, distance=DISTANCE, center=(0.0, 0.0, 0.0)):
    """Camera-to-world matrices of `count` (one of VIEW_COUNTS) views around `center`: the six
    standard cameras first, then the extra ones of VIEW_COUNTS' comment."""
    if count not in VIEW_COUNTS:
        raise ValueError(f"view count must be one of {VIEW_COUNTS}, got {count}")
    azimuths, elevations = list(AZIMUTHS_DEG), list(ELEVATIONS_DEG)
    if count >= 12:
        azimuths += [60.0 * k for k in range(6)]
        elevations += [EXTRA_12_ELEVATIONS_DEG[k % 2] for k in range(6)]
    if count >= 24:
        azimuths += [15.0 + 30.0 * k for k in range(12)]
        elevations += [EXTRA_24_ELEVATIONS_DEG[k % 3] for k in range(12)]
    return orbit_cameras(azimuths, elevations, distance, center)


def framing(radius):
    """Camera distance that frames a bounding sphere of `radius` the way the standard
    layout frames a radius-0.5 object at distance 2.0 (same 30 degree field of view)."""
    return DISTANCE * radius / OBJECT_RADIUS


def ortho_framing(radius):
    """Orthographic view width (world units) that frames a bounding sphere of `radius` the way
    ORTHO_SCALE frames a radius-0.5 object."""
    return ORTHO_SCALE * radius / OBJECT_RADIUS


def evaluation_cameras(distance=DISTANCE):
    """The 24 novel views of the colour metric: azimuth 7.5 + 15k degrees, elevations cycling
    0, 20, -10."""
    azimuths = [7.5 + 15.0 * k for k in range(24)]
    elevations = [(0.0, 20.0, -10.0)[k % 3] for k in range(24)]
    return orbit_cameras(azimuths, elevations, distance)
