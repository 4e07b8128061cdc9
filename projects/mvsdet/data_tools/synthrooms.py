"""SynthRooms: procedurally built, ray-cast indoor scenes with posed RGB-D frames and 3D boxes.

A scene is a room (floor, 4 walls, ceiling) holding 4-15 objects, each built from several box
parts (a table is a top and legs, a chair a seat, back and legs, ...). Every surface has a
procedural texture (some nearly uniform, as real rooms have), Lambertian shading from fixed
point lights (the same for every view) and a smooth per-frame exposure gain. Cameras follow a
handheld-scan-like loop. Rendering is an exact ray cast against the parts (no rasterisation
error), so depth is exact up to the PNG's millimetre quantisation.

Everything is a deterministic function of (seed, scene index): generation order, worker count and
machine do not change a byte. This module is SynthRooms v1 (``--style v1``, the default): shadows
are not cast (one bounce of direct light only). ``synthrooms_v2`` adds what real rooms vary in
(``--style v2``) and an out-of-distribution style family (``--style ood``) on the same ray cast.

Frames: the scene is built in a *room frame* (z up, floor at z = 0, room centred on x = y = 0).
``aligned`` scenes (ScanNet-like) keep that as the axis-aligned frame and store poses in a random
rigid *raw* frame, ``axis_align_matrix`` mapping raw -> aligned as in ScanNet. ``oriented``
scenes (ARKitScenes-like) rotate the room by a random yaw in the world frame, store poses there and
an identity ``axis_align_matrix``; their boxes carry that yaw.
"""
import math
import os.path as osp
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from .. import geometry
from ..classes import SHAPES, TAXONOMIES

# ----------------------------------------------------------------------------------------------
# Part templates. Each returns parts as (centre, half-size, material slot) in the object frame:
# x along the object's front, y from front (-) to back (+), z up, origin at the bottom centre. The
# parts' union spans exactly [-dx/2, dx/2] x [-dy/2, dy/2] x [0, dz], so the box is the object's.
# ----------------------------------------------------------------------------------------------


def _part(x0, x1, y0, y1, z0, z1, mat=0):
    return ((0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)),
            (0.5 * abs(x1 - x0), 0.5 * abs(y1 - y0), 0.5 * abs(z1 - z0)), mat)


def _legs(X, Y, z0, z1, t, mat=1):
    return [_part(sx * X, sx * (X - t), sy * Y, sy * (Y - t), z0, z1, mat)
            for sx in (-1, 1) for sy in (-1, 1)]


def _t_table(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = rng.uniform(0.03, 0.06)
    return [_part(-X, X, -Y, Y, Z - top, Z, 0)] + _legs(X * 0.95, Y * 0.95, 0, Z - top, 0.05)


def _t_stool(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    seat = 0.05
    parts = [_part(-X, X, -Y, Y, Z - seat, Z, 0)] + _legs(X * 0.9, Y * 0.9, 0, Z - seat, 0.04)
    parts.append(_part(-X * 0.9, X * 0.9, -0.02, 0.02, 0.25 * Z, 0.25 * Z + 0.03, 1))  # rung
    return parts


def _t_desk(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = 0.04
    parts = [_part(-X, X, -Y, Y, Z - top, Z, 0), _part(-X, -X + 0.04, -Y, Y, 0, Z - top, 1),
             _part(X - 0.04, X, -Y, Y, 0, Z - top, 1)]
    if rng.random() < 0.6:  # a drawer block under one side
        parts.append(_part(X - 0.45, X - 0.04, -Y + 0.05, Y, 0.1, Z - top, 1))
    return parts


def _t_chair(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    seat_z = rng.uniform(0.42, 0.5) * Z / 0.9
    seat_z = min(seat_z, 0.6 * Z)
    parts = [_part(-X, X, -Y, Y, seat_z - 0.06, seat_z, 0),
             _part(-X, X, Y - 0.06, Y, seat_z, Z, 0)]
    parts += _legs(X * 0.95, Y, 0, seat_z - 0.06, 0.04)
    if rng.random() < 0.4:  # arm rests
        parts += [_part(-X, -X + 0.05, -Y + 0.05, Y, seat_z + 0.18, seat_z + 0.22, 1),
                  _part(X - 0.05, X, -Y + 0.05, Y, seat_z + 0.18, seat_z + 0.22, 1)]
    return parts


def _t_sofa(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    seat = 0.45 * Z / 0.85
    arm = 0.16
    parts = [_part(-X + arm, X - arm, -Y, Y - 0.2, 0.08, seat, 0),
             _part(-X, X, Y - 0.2, Y, 0.08, Z, 0),
             _part(-X, -X + arm, -Y, Y - 0.2, 0.08, 0.7 * Z, 1),
             _part(X - arm, X, -Y, Y - 0.2, 0.08, 0.7 * Z, 1),
             _part(-X + 0.05, X - 0.05, -Y + 0.05, Y - 0.05, 0, 0.08, 1)]
    n = int(rng.integers(2, 4))  # seat cushions
    w = (2 * X - 2 * arm) / n
    for i in range(n):
        x0 = -X + arm + i * w
        parts.append(_part(x0 + 0.01, x0 + w - 0.01, -Y + 0.02, Y - 0.22, seat, seat + 0.07, 2))
    return parts


def _t_bed(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    base = 0.3 * Z
    parts = [_part(-X, X, -Y, Y - 0.06, 0, base, 1),
             _part(-X + 0.03, X - 0.03, -Y + 0.03, Y - 0.08, base, 0.55 * Z, 0),
             _part(-X, X, Y - 0.06, Y, 0, Z, 1)]
    n = 1 if X < 0.6 else 2
    w = (2 * X - 0.2) / n
    for i in range(n):
        x0 = -X + 0.1 + i * w
        parts.append(_part(x0 + 0.03, x0 + w - 0.03, Y - 0.5, Y - 0.12, 0.55 * Z, 0.64 * Z, 2))
    return parts


def _t_cabinet(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y + 0.02, Y, 0, Z, 0)]
    n = int(rng.integers(1, 3)) if X > 0.3 else 1
    w = 2 * X / n
    for i in range(n):  # door panels proud of the body, with handles
        x0 = -X + i * w
        parts.append(_part(x0 + 0.015, x0 + w - 0.015, -Y, -Y + 0.02, 0.05, Z - 0.03, 1))
        hx = x0 + (w - 0.06 if i % 2 == 0 else 0.06)
        parts.append(_part(hx - 0.012, hx + 0.012, -Y, -Y + 0.025, 0.45 * Z, 0.45 * Z + 0.14, 2))
    return parts


def _t_stove(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y, Y, 0, Z - 0.02, 0)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * X * 0.5, sy * Y * 0.5
            parts.append(_part(cx - 0.09, cx + 0.09, cy - 0.09, cy + 0.09, Z - 0.02, Z, 2))
    parts.append(_part(-X * 0.8, X * 0.8, -Y, -Y + 0.015, 0.15, 0.6 * Z, 1))
    return parts


def _t_oven(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.02, Y, 0, Z, 0),
            _part(-X * 0.85, X * 0.85, -Y, -Y + 0.02, 0.2 * Z, 0.75 * Z, 2),
            _part(-X * 0.85, X * 0.85, -Y, -Y + 0.04, 0.8 * Z, 0.84 * Z, 1)]


def _t_counter(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y, Y, Z - 0.04, Z, 2), _part(-X + 0.02, X - 0.02, -Y + 0.05, Y, 0, Z - 0.04, 0)]
    n = max(1, int(2 * X / 0.5))
    w = (2 * X - 0.04) / n
    for i in range(n):
        x0 = -X + 0.02 + i * w
        parts.append(_part(x0 + 0.01, x0 + w - 0.01, -Y + 0.03, -Y + 0.05, 0.1, Z - 0.1, 1))
    return parts


def _t_shelf(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t = 0.025
    parts = [_part(-X, -X + t, -Y, Y, 0, Z, 0), _part(X - t, X, -Y, Y, 0, Z, 0),
             _part(-X, X, Y - 0.01, Y, 0, Z, 1)]
    n = int(rng.integers(3, 6))
    for i in range(n + 1):
        z = i * (Z - t) / n
        parts.append(_part(-X + t, X - t, -Y, Y - 0.01, z, z + t, 0))
        if i < n:  # a row of books of random widths and heights
            x = -X + t + 0.01
            gap = (Z - t) / n - t
            while True:
                bw = float(rng.uniform(0.03, 0.09))
                if x + bw > X - t - 0.01:
                    break
                if rng.random() < 0.8:
                    bh = float(rng.uniform(0.5, 0.9)) * gap
                    parts.append(_part(x, x + bw, -Y + 0.04, Y - 0.02, z + t, z + t + bh,
                                       2 + int(rng.integers(0, 3))))
                x += bw + 0.002
    return parts


def _t_door(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y + 0.02, Y, 0, Z, 1), _part(-X + 0.06, X - 0.06, -Y + 0.01, -Y + 0.02, 0, Z - 0.06, 0)]
    kx = X - 0.1 if rng.random() < 0.5 else -X + 0.1
    parts.append(_part(kx - 0.03, kx + 0.03, -Y, -Y + 0.01, 0.95, 1.05, 2))
    return parts


def _t_window(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    f = 0.06
    return [_part(-X, X, -Y, Y, 0, f, 0), _part(-X, X, -Y, Y, Z - f, Z, 0),
            _part(-X, -X + f, -Y, Y, 0, Z, 0), _part(X - f, X, -Y, Y, 0, Z, 0),
            _part(-0.02, 0.02, -Y, Y, 0, Z, 0),
            _part(-X + f, X - f, Y - 0.03, Y, f, Z - f, 1)]


def _t_picture(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    f = 0.04
    return [_part(-X, X, -Y, Y, 0, f, 0), _part(-X, X, -Y, Y, Z - f, Z, 0),
            _part(-X, -X + f, -Y, Y, 0, Z, 0), _part(X - f, X, -Y, Y, 0, Z, 0),
            _part(-X + f, X - f, -Y + 0.01, Y, f, Z - f, 1)]


def _t_tv(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.005, Y - 0.04, 0, Z, 0),
            _part(-X + 0.02, X - 0.02, -Y, -Y + 0.005, 0.02, Z - 0.02, 1),
            _part(-0.2 * X, 0.2 * X, Y - 0.04, Y, 0.2 * Z, 0.8 * Z, 0)]


def _t_curtain(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    n = int(rng.integers(5, 10))
    w = 2 * X / n
    parts = [_part(-X, X, Y - 0.03, Y, Z - 0.04, Z, 1)]  # rod
    for i in range(n):
        y0 = -Y if i % 2 == 0 else -Y + 0.5 * Y
        parts.append(_part(-X + i * w, -X + (i + 1) * w, y0, Y - 0.03, 0, Z - 0.04, 0))
    return parts


def _t_toilet(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-0.5 * X, 0.5 * X, -Y + 0.15, Y - 0.18, 0, 0.3, 0),
            _part(-X, X, -Y, Y - 0.18, 0.3, 0.42, 0),
            _part(-X * 0.85, X * 0.85, -Y + 0.03, Y - 0.21, 0.42, 0.44, 1),
            _part(-X, X, Y - 0.18, Y, 0.3, Z, 0)]


def _t_sink(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t = 0.04
    return [_part(-0.3 * X, 0.3 * X, -0.2 * Y, Y, 0, Z - 0.15, 1),
            _part(-X, X, -Y, Y, Z - 0.17, Z - 0.13, 0),
            _part(-X, -X + t, -Y, Y, Z - 0.13, Z, 0), _part(X - t, X, -Y, Y, Z - 0.13, Z, 0),
            _part(-X, X, -Y, -Y + t, Z - 0.13, Z, 0), _part(-X, X, Y - t, Y, Z - 0.13, Z, 0),
            _part(-0.02, 0.02, Y - 0.12, Y - t, Z, Z + 0.0001, 2)]


def _t_bathtub(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t = 0.07
    return [_part(-X, X, -Y, Y, 0, 0.08, 0),
            _part(-X, -X + t, -Y, Y, 0.08, Z, 0), _part(X - t, X, -Y, Y, 0.08, Z, 0),
            _part(-X + t, X - t, -Y, -Y + t, 0.08, Z, 0), _part(-X + t, X - t, Y - t, Y, 0.08, Z, 0),
            _part(-X + t, X - t, -Y + t, Y - t, 0.08, 0.12, 1)]


def _t_bin(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X * 0.92, X * 0.92, -Y * 0.92, Y * 0.92, 0, Z - 0.04, 0),
            _part(-X, X, -Y, Y, Z - 0.04, Z, 1)]


def _t_fireplace(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, -0.5 * X, -Y + 0.05, Y, 0, Z - 0.08, 0),
            _part(0.5 * X, X, -Y + 0.05, Y, 0, Z - 0.08, 0),
            _part(-X, X, -Y, Y, Z - 0.08, Z, 1),
            _part(-0.5 * X, 0.5 * X, -Y + 0.05, Y, 0.7 * (Z - 0.08), Z - 0.08, 0),
            _part(-0.5 * X, 0.5 * X, Y - 0.1, Y, 0, 0.7 * (Z - 0.08), 2),
            _part(-0.5 * X, 0.5 * X, -Y + 0.05, Y - 0.1, 0, 0.05, 2)]


TEMPLATES = {
    'table': _t_table, 'stool': _t_stool, 'desk': _t_desk, 'chair': _t_chair, 'sofa': _t_sofa,
    'bed': _t_bed, 'cabinet': _t_cabinet, 'stove': _t_stove, 'oven': _t_oven,
    'counter': _t_counter, 'shelf': _t_shelf, 'door': _t_door, 'window': _t_window,
    'picture': _t_picture, 'tv': _t_tv, 'curtain': _t_curtain, 'toilet': _t_toilet,
    'sink': _t_sink, 'bathtub': _t_bathtub, 'bin': _t_bin, 'fireplace': _t_fireplace,
}

# ----------------------------------------------------------------------------------------------
# Materials: procedural albedo textures evaluated in surface coordinates (metres).
# ----------------------------------------------------------------------------------------------
LATTICE = 32  # value-noise lattice per material (periodic)
PATTERNS = ('noise', 'stripes', 'tiles', 'plain')


@dataclass
class Materials:
    """Stacked material parameters, gathered per pixel at shading time."""
    pattern: torch.Tensor  # (Q,) long index into PATTERNS
    color1: torch.Tensor  # (Q, 3)
    color2: torch.Tensor  # (Q, 3)
    freq: torch.Tensor  # (Q,) features per metre
    contrast: torch.Tensor  # (Q,)
    lattice: torch.Tensor  # (Q, LATTICE, LATTICE)


def _random_material(rng, kind):
    """kind: 'floor' | 'wall' | 'ceiling' | 'object'. Returns one material's parameters."""
    hue_base = rng.random(3)
    if kind == 'ceiling':
        pattern, contrast = 'plain', rng.uniform(0.02, 0.06)
        c1 = 0.8 + 0.15 * rng.random(3)
    elif kind == 'wall':
        pattern = rng.choice(['noise', 'plain', 'stripes', 'noise'])
        contrast = rng.uniform(0.05, 0.12) if pattern == 'plain' else rng.uniform(0.25, 0.6)
        c1 = 0.45 + 0.45 * hue_base
    elif kind == 'floor':
        pattern = rng.choice(['stripes', 'tiles', 'noise'])
        contrast = rng.uniform(0.35, 0.7)
        c1 = 0.25 + 0.5 * hue_base
    else:
        pattern = rng.choice(['noise', 'stripes', 'tiles', 'noise', 'plain'])
        contrast = rng.uniform(0.1, 0.2) if pattern == 'plain' else rng.uniform(0.35, 0.8)
        c1 = 0.1 + 0.85 * rng.random(3)
    c2 = np.clip(c1 * rng.uniform(0.3, 0.8) + rng.uniform(-0.1, 0.1, 3), 0.02, 1)
    freq = {'noise': rng.uniform(6, 14), 'stripes': rng.uniform(4, 12), 'tiles': rng.uniform(2, 5),
            'plain': rng.uniform(3, 6)}[pattern]
    lattice = rng.random((LATTICE, LATTICE))
    return PATTERNS.index(pattern), c1, c2, freq, contrast, lattice


def _stack_materials(mats, cls=Materials) -> Materials:
    """Per-material tuples (pattern, then ``cls``'s other fields in order) -> ``cls``."""
    cols = list(zip(*mats))
    t = lambda x, dt=torch.float32: torch.as_tensor(np.array(x), dtype=dt)  # noqa: E731
    return cls(t(cols[0], torch.long), *(t(c) for c in cols[1:]))


def _value_noise(lat: torch.Tensor, mat: torch.Tensor, u: torch.Tensor, v: torch.Tensor):
    """Bilinear periodic value noise. lat (Q, L, L); mat, u, v (P,) -> (P,) in [0, 1]."""
    L = lat.shape[-1]
    flat = lat.reshape(-1)
    u0, v0 = torch.floor(u), torch.floor(v)
    fu, fv = u - u0, v - v0
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)  # smoothstep: no lattice seams
    iu0, iv0 = u0.long() % L, v0.long() % L
    iu1, iv1 = (iu0 + 1) % L, (iv0 + 1) % L
    base = mat * L * L
    g = lambda a, b: flat[base + b * L + a]  # noqa: E731
    return ((g(iu0, iv0) * (1 - fu) + g(iu1, iv0) * fu) * (1 - fv)
            + (g(iu0, iv1) * (1 - fu) + g(iu1, iv1) * fu) * fv)


def patterns(lat: torch.Tensor, mat: torch.Tensor, u: torch.Tensor, v: torch.Tensor):
    """v1's four patterns at scaled coordinates (u, v) (P,) -> (noise, stripes, tiles, plain),
    each (P,) in [0, 1], in ``PATTERNS`` order."""
    n1 = _value_noise(lat, mat, u, v)
    n2 = _value_noise(lat, mat, u * 3.1 + 7.3, v * 3.1 + 1.9)
    fine = 0.65 * n1 + 0.35 * n2
    stripes = 0.5 + 0.5 * torch.sin(u * 2 * math.pi + 3 * n1)
    stripes = 0.6 * stripes + 0.4 * n2
    tu, tv = torch.floor(u), torch.floor(v)
    tile_id = _value_noise(lat, mat, tu * 1.37, tv * 2.11)
    grout = ((u - tu < 0.06) | (v - tv < 0.06)).float()
    tiles = (0.7 * tile_id + 0.3 * n2) * (1 - grout)
    return fine, stripes, tiles, n1


def shade_albedo(m: Materials, mat: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Albedo of surface points. mat (P,) material ids, (u, v) (P,) surface coords in metres -> (P, 3)."""
    f = m.freq[mat]
    pat = m.pattern[mat]
    fine, stripes, tiles, plain = patterns(m.lattice, mat, u * f, v * f)
    t = torch.where(pat == 0, fine, torch.where(pat == 1, stripes, torch.where(pat == 2, tiles, plain)))
    w = (t * m.contrast[mat]).unsqueeze(1)
    return m.color1[mat] * (1 - w) + m.color2[mat] * w


# ----------------------------------------------------------------------------------------------
# Scenes
# ----------------------------------------------------------------------------------------------


@dataclass
class Scene:
    """One room. Parts are oriented boxes in the room frame (z up, floor z = 0)."""
    room: np.ndarray  # (3,) Lx, Ly, Lz; interior spans [-Lx/2, Lx/2] x [-Ly/2, Ly/2] x [0, Lz]
    part_center: torch.Tensor  # (Q, 3)
    part_half: torch.Tensor  # (Q, 3)
    part_yaw: torch.Tensor  # (Q,)
    part_mat: torch.Tensor  # (Q,) material ids
    part_inst: torch.Tensor  # (Q,) object index
    room_mats: torch.Tensor  # (6,) materials of faces -x, +x, -y, +y, floor, ceiling
    materials: Materials
    lights: torch.Tensor  # (L, 4) xyz + intensity, room frame
    objects: List[Dict] = field(default_factory=list)  # class name, label, box (room frame)
    world_from_room: np.ndarray = None  # (4, 4): room frame -> the frame boxes are given in
    raw_from_world: np.ndarray = None  # (4, 4): that frame -> the frame poses are stored in
    # v2 only (see synthrooms_v2): light colours, what AO and cameras must respect, the style
    light_rgb: Optional[torch.Tensor] = None  # (L, 3) colour x intensity of each light
    ambient: Optional[torch.Tensor] = None  # (3,)
    footprints: Optional[torch.Tensor] = None  # (F, 4) xy min / max of what stands on the floor
    blocks: Optional[List] = None  # [(lo (3,), hi (3,))] AABBs of everything solid
    record: Optional[Dict] = None  # what the scene drew: texture families, lights, clutter, ...


def _rect_overlap(a, b, margin=0.03):
    """3D AABB overlap of (min(3), max(3)) pairs, with a safety margin."""
    return bool(np.all(a[0] < b[1] + margin) and np.all(b[0] < a[1] + margin))


def _aabb(center, dims, yaw):
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex = 0.5 * (dims[0] * c + dims[1] * s)
    ey = 0.5 * (dims[0] * s + dims[1] * c)
    lo = np.array([center[0] - ex, center[1] - ey, center[2]])
    hi = np.array([center[0] + ex, center[1] + ey, center[2] + dims[2]])
    return lo, hi


def build_scene(rng: np.random.Generator, boxes: str = 'aligned', min_objects: int = 4,
                max_objects: int = 15, room_range=(3.0, 7.0)) -> Scene:
    """Sample a room and its objects. ``boxes``: 'aligned' (ScanNet classes) | 'oriented' (ARKit)."""
    classes = TAXONOMIES[boxes]
    Lx, Ly = rng.uniform(*room_range, size=2)
    Lz = rng.uniform(2.5, 3.0)
    room = np.array([Lx, Ly, Lz])
    mats = [_random_material(rng, k) for k in ('wall', 'wall', 'wall', 'wall', 'floor', 'ceiling')]
    if rng.random() < 0.6:  # rooms often share one wall paint
        mats[1] = mats[2] = mats[3] = mats[0]
    room_mats = list(range(6))
    weights = np.array([SHAPES[c][4] for c in classes])
    weights = weights / weights.sum()
    n_target = int(rng.integers(min_objects, max_objects + 1))
    placed_boxes, objects, parts = [], [], []
    attempts = 0
    while len(objects) < n_target and attempts < 400:
        attempts += 1
        label = int(rng.choice(len(classes), p=weights))
        name = classes[label]
        if sum(o['label'] == label for o in objects) >= (6 if name in ('chair', 'stool') else 2):
            continue  # a room holds a few of each kind, not a warehouse of one
        template, mean, placement, mount, _ = SHAPES[name]
        dims = np.array(mean) * rng.uniform(0.8, 1.2, size=3)
        if placement == 'mounted':
            dims[1] = mean[1] * rng.uniform(0.9, 1.1)
        dims[2] = min(dims[2], Lz - 0.1 - (mount[1] if mount else 0))
        pose = place_object(rng, dims, placement, mount, room, boxes, placed_boxes)
        if pose is None:
            continue
        center, yaw, lo, hi = pose
        placed_boxes.append((lo, hi))
        m0 = len(mats)
        mats += [_random_material(rng, 'object') for _ in range(5)]
        for (pc, ph, slot) in TEMPLATES[template](dims, rng):
            parts.append((to_room(pc, center, yaw), ph, yaw, m0 + min(slot, 4), len(objects)))
        objects.append(dict(name=name, label=label, center=center + np.array([0, 0, dims[2] / 2]),
                            dims=dims, yaw=yaw))
    lights = []
    for _ in range(int(rng.integers(2, 4))):
        lights.append([*(rng.uniform(-0.35, 0.35, 2) * room[:2]), Lz - 0.2, rng.uniform(0.8, 1.4)])
    return scene_from_parts(room, parts, room_mats, _stack_materials(mats), lights, objects)


def scene_from_parts(room, parts, room_mats, materials, lights, objects, **extra) -> Scene:
    """A Scene from ``parts``, a list of (centre (3,), half-size (3,), yaw, material, instance)
    in the room frame; ``extra`` sets Scene's other fields."""
    f32 = lambda x: torch.as_tensor(np.array(x), dtype=torch.float32)  # noqa: E731
    return Scene(room=room,
                 part_center=f32([p[0] for p in parts]).reshape(-1, 3),
                 part_half=f32([p[1] for p in parts]).reshape(-1, 3),
                 part_yaw=f32([p[2] for p in parts]).reshape(-1),
                 part_mat=torch.as_tensor([p[3] for p in parts], dtype=torch.long),
                 part_inst=torch.as_tensor([p[4] for p in parts], dtype=torch.long),
                 room_mats=torch.as_tensor(room_mats), materials=materials,
                 lights=f32(lights), objects=objects, **extra)


# The yaw of an object against wall 0: -x, 1: +x, 2: -y, 3: +y. This turns the x walls' objects'
# fronts (-y local) to the wall; SynthRooms v2 turns them into the room.
V1_WALL_YAW = {0: -math.pi / 2, 1: math.pi / 2, 2: math.pi, 3: 0.0}


def to_room(pc, center, yaw) -> np.ndarray:
    """An object-frame point (3,) in the room frame, the object at ``center`` turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * pc[0] - s * pc[1], s * pc[0] + c * pc[1], pc[2]]) + center


def place_object(rng, dims, placement, mount, room, boxes, placed, wall_yaw=V1_WALL_YAW,
                 free_zone=0.55):
    """Draw a pose for an object of ``dims`` placed ``free`` on the floor, against a ``wall`` or
    ``mounted`` on one, clear of the AABBs ``placed``. -> (centre of its bottom (3,), yaw, AABB lo,
    hi), or None when the draw does not fit (the caller draws another object)."""
    Lx, Ly = room[0], room[1]
    if placement == 'free':
        yaw = rng.uniform(-math.pi, math.pi) if boxes == 'oriented' else \
            rng.integers(0, 4) * math.pi / 2
        lo_xy = -room[:2] / 2 + 0.3
        xy = rng.uniform(lo_xy, -lo_xy)
        z0 = 0.0
    else:
        wall = int(rng.integers(0, 4))  # object back to the wall
        yaw = wall_yaw[wall]
        along = room[1] if wall < 2 else room[0]
        if dims[0] > along - 0.4:
            return None
        t = rng.uniform(-(along - dims[0]) / 2 + 0.1, (along - dims[0]) / 2 - 0.1)
        # mounted objects sit on the wall (a few mm proud of it), furniture a little off it
        inset = dims[1] / 2 + (0.008 if placement == 'mounted' else rng.uniform(0.02, 0.1))
        xy = np.array({0: [-Lx / 2 + inset, t], 1: [Lx / 2 - inset, t], 2: [t, -Ly / 2 + inset],
                       3: [t, Ly / 2 - inset]}[wall])
        z0 = rng.uniform(*mount) if placement == 'mounted' else 0.0
        if boxes == 'oriented' and placement == 'wall':
            yaw += rng.uniform(-0.12, 0.12)
    center = np.array([xy[0], xy[1], z0])
    lo, hi = _aabb(center, dims, yaw)
    if np.any(lo[:2] < -room[:2] / 2 + 0.005) or np.any(hi[:2] > room[:2] / 2 - 0.005):
        return None
    # tall furniture stays clear of the room centre, where the camera loop runs
    if placement != 'mounted' and dims[2] > 1.1 and np.all(np.abs(center[:2]) < room[:2] / 2 - 1.2):
        return None
    if any(_rect_overlap((lo, hi), b) for b in placed):
        return None
    if placement == 'free' and np.all(np.abs(center[:2]) < free_zone) and dims[2] > 1.0:
        return None
    return center, yaw, lo, hi


def sample_trajectory(rng: np.random.Generator, scene: Scene, n_views: int) -> torch.Tensor:
    """Handheld-scan-like loop of camera-to-room poses (OpenCV convention). -> (V, 4, 4) float64.

    The camera walks an ellipse around the room centre, height 1.2-1.8 m with smooth bobbing,
    looking across the room at a slowly wandering target somewhat below eye level.
    """
    Lx, Ly, _ = scene.room
    rx, ry = max(0.25, Lx / 2 - 1.2), max(0.25, Ly / 2 - 1.2)
    rx, ry = min(rx, 0.45 * Lx / 2 + 0.3), min(ry, 0.45 * Ly / 2 + 0.3)
    sweep = rng.uniform(1.6, 2.0) * math.pi
    t = np.linspace(0, 1, n_views)
    theta = rng.uniform(0, 2 * math.pi) + sweep * t * rng.choice([-1, 1])
    ph = rng.uniform(0, 2 * math.pi, size=6)
    wob = lambda k, amp, fr: amp * np.sin(fr * 2 * math.pi * t + ph[k])  # noqa: E731
    eye = np.stack([rx * np.cos(theta) + wob(0, 0.1, 1.3), ry * np.sin(theta) + wob(1, 0.1, 1.7),
                    rng.uniform(1.35, 1.65) + wob(2, 0.15, 1.1)], 1)
    eye[:, 2] = np.clip(eye[:, 2], 1.2, 1.8)
    # look outward-across: the target sits beyond the centre, on the far side of the loop
    look = theta + math.pi + wob(3, 0.35, 0.9)
    dist = 0.6 * min(Lx, Ly)
    target = np.stack([eye[:, 0] + dist * np.cos(look), eye[:, 1] + dist * np.sin(look),
                       rng.uniform(0.5, 0.9) + wob(4, 0.2, 1.4)], 1)
    up = np.stack([wob(5, 0.05, 0.7), np.zeros(n_views), np.ones(n_views)], 1)  # slight roll
    return geometry.look_at(torch.as_tensor(eye), torch.as_tensor(target), torch.as_tensor(up))


# ----------------------------------------------------------------------------------------------
# Ray casting
# ----------------------------------------------------------------------------------------------


_CORNER_SIGNS = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                             dtype=torch.float32)


def camera_loop(n_views: int, seed: int = 0, image_hw=(240, 320)):
    """A handheld loop of ``n_views`` cameras in a SynthRooms room of ``seed`` (for benchmarks and
    checks that need realistic camera overlap but no images). -> K (N, 3, 3) for the image size
    (ScanNet's colour camera scaled to its width), cam2world (N, 4, 4) float32 in the room's
    frame, the volume origin (3,) the test pipeline would give a room centred at 0."""
    rng = np.random.default_rng(seed)
    scene = build_scene(rng)
    c2w = sample_trajectory(rng, scene, n_views).float()
    H, W = image_hw
    f = 577.0 * W / 640
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.]]).expand(n_views, 3, 3)
    return K.contiguous(), c2w, torch.tensor([0., 0., 1.6])


def _screen_rects(scene: Scene, proj: torch.Tensor, H: int, W: int) -> List:
    """Pixel rectangles (v0, v1, u0, u1) each part can cover, None when it cannot be seen.

    A part straddling the camera plane gets the full image (its projection is unbounded).
    """
    R = geometry.yaw_rotation(scene.part_yaw)  # (Q, 3, 3)
    corners = torch.einsum('qij,qkj->qki', R, _CORNER_SIGNS * scene.part_half[:, None])
    corners = corners + scene.part_center[:, None]  # (Q, 8, 3)
    uv, d = geometry.project_points(corners.reshape(-1, 3), proj.float()[None])
    uv, d = uv[0].reshape(-1, 8, 2), d[0].reshape(-1, 8)
    lo = uv.min(1).values.floor().long()
    hi = uv.max(1).values.ceil().long() + 1
    behind_all = (d <= 0.05).all(1).tolist()
    behind_any = (d <= 0.05).any(1).tolist()
    rects = []
    for q, (l, h) in enumerate(zip(lo.tolist(), hi.tolist())):
        if behind_all[q]:
            rects.append(None)
        elif behind_any[q]:
            rects.append((0, H, 0, W))
        else:
            u0, v0, u1, v1 = max(l[0], 0), max(l[1], 0), min(h[0], W), min(h[1], H)
            rects.append((v0, v1, u0, u1) if (u0 < u1 and v0 < v1) else None)
    return rects


def cast_rays(scene: Scene, K: torch.Tensor, cam2room: torch.Tensor, H: int, W: int):
    """The nearest surface along every pixel's ray (room faces and parts).

    Args:
        K (3, 3) intrinsics, cam2room (4, 4) camera-to-room pose, image size H x W.
    Returns:
        o (3,) camera centre, dirs (H, W, 3) ray directions with camera z = 1 (so t is depth),
        depth (H, W) camera z, part (H, W) long part index (-1 for a room face), axis and side
        (H, W) long: the room face each ray leaves through (face = 2 * axis + side).
    """
    o, dirs = geometry.pixel_rays(K[None].float(), cam2room[None].float(), H, W)
    o, dirs = o[0], dirs[0].reshape(H, W, 3)  # directions have camera z = 1: t is depth
    half = torch.as_tensor(scene.room / 2, dtype=torch.float32)
    lo = torch.stack([-half[0], -half[1], torch.tensor(0.)])
    hi = torch.stack([half[0], half[1], torch.tensor(float(scene.room[2]))])
    # room interior: exit distance along each axis, the nearest is the surface seen
    inv = 1.0 / torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9), dirs)
    t_axis = torch.where(dirs > 0, (hi - o) * inv, (lo - o) * inv)  # (H, W, 3)
    depth, axis = t_axis.min(-1)
    side = torch.gather((dirs > 0).long(), -1, axis[..., None])[..., 0]
    part = torch.full((H, W), -1, dtype=torch.long)
    proj = geometry.projection_matrices(K[None].double(), cam2room[None].double())[0]
    for q, rect in enumerate(_screen_rects(scene, proj, H, W)):
        if rect is None:
            continue
        v0, v1, u0, u1 = rect
        d = dirs[v0:v1, u0:u1]
        Rt = geometry.yaw_rotation(scene.part_yaw[q]).T
        ol = Rt @ (o - scene.part_center[q])
        dl = d @ Rt.T
        hq = scene.part_half[q]
        invl = 1.0 / torch.where(dl.abs() < 1e-9, torch.full_like(dl, 1e-9), dl)
        t1, t2 = (-hq - ol) * invl, (hq - ol) * invl
        tmin = torch.minimum(t1, t2).max(-1).values
        tmax = torch.maximum(t1, t2).min(-1).values
        zb = depth[v0:v1, u0:u1]
        hit = (tmax >= tmin) & (tmin > 1e-4) & (tmin < zb)
        if hit.any():
            depth[v0:v1, u0:u1] = torch.where(hit, tmin, zb)
            part[v0:v1, u0:u1] = torch.where(hit, torch.full_like(hit, q, dtype=torch.long),
                                             part[v0:v1, u0:u1])
    return o, dirs, depth, part, axis, side


def surface_at(scene: Scene, o, dirs, depth, part, axis, side):
    """Geometry of the surfaces ``cast_rays`` found, all (H, W, ...).

    Returns a dict: ``pts`` (H, W, 3) room-frame points, ``normal`` (H, W, 3) unit normals facing
    the room (outwards for parts, inwards for room faces), ``u``, ``v`` (H, W) texture coordinates
    in metres, ``mat`` (H, W) material ids, ``is_part`` (H, W) bool and ``face`` (H, W) the room
    face (meaningful where not ``is_part``).
    """
    face = axis * 2 + side  # 0: -x, 1: +x, 2: -y, 3: +y, 4: floor, 5: ceiling
    pts = o + dirs * depth[..., None]  # (H, W, 3) room frame
    # surface frames: room faces
    is_part = part >= 0
    pc = torch.where(is_part[..., None], scene.part_center[part.clamp(min=0)], torch.zeros(3))
    yaw = torch.where(is_part, scene.part_yaw[part.clamp(min=0)], torch.zeros(()))
    c, s = torch.cos(yaw), torch.sin(yaw)
    rel = pts - pc
    local = torch.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1],
                         rel[..., 2]], -1)
    hq = torch.where(is_part[..., None], scene.part_half[part.clamp(min=0)], torch.ones(3))
    pax = (local.abs() / hq).argmax(-1)  # the face of the part that was hit
    psign = torch.gather(torch.sign(local), -1, pax[..., None])[..., 0]
    # room face normals point inwards; part normals outwards
    n_axis = torch.where(is_part, pax, axis)
    n_sign = torch.where(is_part, psign, -(side.float() * 2 - 1))
    n_local = torch.nn.functional.one_hot(n_axis, 3).float() * n_sign[..., None]
    n_world = torch.stack([c * n_local[..., 0] - s * n_local[..., 1],
                           s * n_local[..., 0] + c * n_local[..., 1], n_local[..., 2]], -1)
    n_world = torch.where(is_part[..., None], n_world, n_local)
    # texture coordinates: the two in-plane coordinates of the face (local for parts)
    coords = torch.where(is_part[..., None], local + pc * 0.37, pts)  # part offset varies texture
    ua = torch.where(n_axis == 0, 1, 0)
    va = torch.where(n_axis == 2, 1, 2)
    u = torch.gather(coords, -1, ua[..., None])[..., 0]
    v = torch.gather(coords, -1, va[..., None])[..., 0]
    mat = torch.where(is_part, scene.part_mat[part.clamp(min=0)], scene.room_mats[face])
    return dict(pts=pts, normal=n_world, u=u, v=v, mat=mat, is_part=is_part, face=face)


def render_view(scene: Scene, K: torch.Tensor, cam2room: torch.Tensor, H: int, W: int,
                exposure: float = 1.0) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast one view of a scene.

    Args:
        K (3, 3) intrinsics, cam2room (4, 4) camera-to-room pose, image size H x W.
    Returns:
        rgb (H, W, 3) uint8, depth (H, W) float32 camera z in metres, inst (H, W) int64 object
        index per pixel (-1 for room surfaces).
    """
    o, dirs, depth, part, axis, side = cast_rays(scene, K, cam2room, H, W)
    srf = surface_at(scene, o, dirs, depth, part, axis, side)
    pts, n_world, u, v, mat, is_part = (srf[k] for k in ('pts', 'normal', 'u', 'v', 'mat', 'is_part'))
    albedo = shade_albedo(scene.materials, mat.reshape(-1), u.reshape(-1), v.reshape(-1))
    albedo = albedo.reshape(H, W, 3)
    light = torch.full((H, W), 0.28)
    for lx, ly, lz, li in scene.lights.tolist():
        to_l = torch.tensor([lx, ly, lz]) - pts
        dist2 = (to_l ** 2).sum(-1)
        cos = ((to_l * n_world).sum(-1) / dist2.sqrt().clamp(min=1e-6)).clamp(min=0)
        light = light + li * cos / (1 + 0.12 * dist2)
    rgb = (albedo * light[..., None] * exposure).clamp(0, 1)
    rgb8 = (rgb * 255 + 0.5).to(torch.uint8).numpy()
    inst = torch.where(is_part, scene.part_inst[part.clamp(min=0)], torch.full_like(part, -1))
    return rgb8, depth.numpy().astype(np.float32), inst.numpy()


# ----------------------------------------------------------------------------------------------
# Scenes on disk
# ----------------------------------------------------------------------------------------------
MIN_VISIBLE_PIXELS = 80  # an object seen by fewer pixels in every view is not annotated


def _rigid(yaw: float, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = geometry.yaw_rotation(torch.tensor(yaw, dtype=torch.float64)).numpy()
    T[:3, 3] = t
    return T


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The scene's own stream: independent of generation order and worker count."""
    return np.random.default_rng([int(seed), int(index), 0x5EED])


def generate_scene(seed: int, index: int, n_views: int, boxes: str = 'aligned',
                   image_size=(240, 320), frames: Optional[Sequence[int]] = None,
                   style: str = 'v1', items: Optional[Sequence[str]] = None):
    """Build and render one scene in memory.

    ``frames`` renders only those frames of the ``n_views``-frame trajectory (each exactly as the
    full scene has it; boxes are then kept by their visibility in these frames): tests use it
    to make a few views of a scene cheaply. ``style``: 'v1' | 'v2' | 'ood' (``synthrooms_v2``);
    ``items`` turns on only some of v2's additions (default: all).

    Returns:
        dict with ``scene`` (Scene), ``K`` (3, 3), ``cam2room`` (V, 4, 4), ``rgb`` (V, H, W, 3)
        uint8, ``depth`` (V, H, W) float32 metres, ``inst`` (V, H, W) object index per pixel,
        ``boxes`` (n, 6|7) in the annotation frame and ``labels`` (n,), after dropping objects
        that no view sees, and ``record`` (what the scene drew; None for v1).
    """
    from . import synthrooms_v2
    spec = synthrooms_v2.get_style(style, items)
    H, W = image_size
    if spec is not None:
        scene, K, cam2room, rgb, depth, inst, rng = synthrooms_v2.generate(
            seed, index, n_views, boxes, image_size, frames, spec)
    else:
        rng = scene_rng(seed, index)
        scene = build_scene(rng, boxes)
        cam2room = sample_trajectory(rng, scene, n_views)
        f = rng.uniform(0.85, 0.95) * W
        K = torch.tensor([[f, 0, (W - 1) / 2 + rng.uniform(-2, 2)],
                          [0, f, (H - 1) / 2 + rng.uniform(-2, 2)], [0, 0, 1]], dtype=torch.float64)
        # smooth auto-exposure drift
        ph = rng.uniform(0, 2 * math.pi)
        exposure = 1 + 0.08 * np.sin(np.linspace(0, rng.uniform(2, 5), n_views) + ph)
        rgb, depth, inst = [], [], []
        frames = range(n_views) if frames is None else [int(v) for v in frames]
        cam2room = cam2room[list(frames)]
        for v, pose in zip(frames, cam2room):
            c, d, i = render_view(scene, K, pose, H, W, float(exposure[v]))
            rgb.append(c)
            depth.append(d)
            inst.append(i)
        rgb, depth = np.stack(rgb), np.stack(depth)
    inst = np.stack(inst)
    n_obj = len(scene.objects)
    counts = np.stack([np.bincount(i[i >= 0], minlength=n_obj) for i in inst]) if n_obj else \
        np.zeros((len(inst), 0), int)
    keep = [k for k in range(n_obj) if counts[:, k].max() >= MIN_VISIBLE_PIXELS]
    # frames: aligned keeps the room frame as the annotation frame; oriented yaws the room
    if boxes == 'aligned':
        world_from_room = np.eye(4)
        raw_from_world = _rigid(rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3, 3) * [1, 1, 0.2])
    else:
        world_from_room = _rigid(rng.uniform(-math.pi, math.pi), rng.uniform(-2, 2, 3) * [1, 1, 0])
        raw_from_world = np.eye(4)
    scene.world_from_room, scene.raw_from_world = world_from_room, raw_from_world
    room_yaw = math.atan2(world_from_room[1, 0], world_from_room[0, 0])
    out_boxes, labels = [], []
    for k in keep:
        o = scene.objects[k]
        c = geometry.transform_points(o['center'], world_from_room)
        dx, dy, dz = o['dims']
        if boxes == 'aligned':
            quarter = int(round(o['yaw'] / (math.pi / 2))) % 2
            if quarter:
                dx, dy = dy, dx
            out_boxes.append([*c, dx, dy, dz])
        else:
            yaw = (o['yaw'] + room_yaw + math.pi) % (2 * math.pi) - math.pi
            out_boxes.append([*c, dx, dy, dz, yaw])
        labels.append(o['label'])
    return dict(scene=scene, K=K.numpy(), cam2room=cam2room.numpy(), rgb=rgb,
                depth=depth, inst=inst, keep=keep, record=scene.record,
                boxes=np.array(out_boxes, dtype=np.float64).reshape(-1, 6 if boxes == 'aligned' else 7),
                labels=np.array(labels, dtype=np.int64))


def write_scene(out_dir: str, scene_id: str, seed: int, index: int, n_views: int, boxes: str,
                image_size, style: str = 'v1', items: Optional[Sequence[str]] = None) -> dict:
    """Render one scene and write it in the ScanNet posed-images layout. Returns its info dict."""
    from ..io import SceneDirWriter, encode_depth_png, encode_jpg, matrix_text
    g = generate_scene(seed, index, n_views, boxes, image_size, style=style, items=items)
    quality = g['record']['jpeg_quality'] if g['record'] else 92
    scene = g['scene']
    world_from_room, raw_from_world = scene.world_from_room, scene.raw_from_world
    cam2raw = raw_from_world @ world_from_room @ g['cam2room']
    axis_align = np.linalg.inv(raw_from_world)
    K4 = np.eye(4)
    K4[:3, :3] = g['K']
    rel = osp.join('posed_images', scene_id)
    with SceneDirWriter(out_dir, scene_id) as w:
        w.write('intrinsic.txt', matrix_text(K4))
        for v in range(n_views):
            w.write(f'{v:05d}.jpg', encode_jpg(g['rgb'][v], quality))
            w.write(f'{v:05d}.png', encode_depth_png(g['depth'][v]))
            w.write(f'{v:05d}.txt', matrix_text(cam2raw[v]))
    info = dict(
        sample_idx=scene_id,
        img_paths=[osp.join(rel, f'{v:05d}.jpg') for v in range(n_views)],
        depth_paths=[osp.join(rel, f'{v:05d}.png') for v in range(n_views)],
        cam2img=[K4.tolist()] * n_views,
        cam2world=cam2raw.tolist(),
        axis_align_matrix=axis_align.tolist(),
        image_shape=list(image_size),
        depth_shift=1000.0,
        instances=[dict(bbox_3d=b.tolist(), bbox_label_3d=int(l))
                   for b, l in zip(g['boxes'], g['labels'])],
    )
    if g['record'] is not None:
        info['synthrooms_style'] = g['record']
    return info


def _write_scene_star(args):
    return write_scene(*args)


def create_split(out_dir: str, split: str, num_scenes: int, views_per_scene: int, seed: int,
                 boxes: str = 'aligned', image_size=(240, 320), workers: int = 2,
                 overwrite: bool = False, progress: bool = True, style: str = 'v1',
                 items: Optional[Sequence[str]] = None) -> str:
    """Generate ``num_scenes`` scenes and ``<out_dir>/synthrooms_infos_<split>.pkl``. Returns its path.

    ``style`` 'v1' | 'v2' | 'ood'; ``items`` (v2 and ood only) keeps only those v2 additions.
    """
    from ..io import atomic_dump_pickle, check_int_at_least, prepare_output
    from .synthrooms_v2 import get_style
    spec = get_style(style, items)  # checks both before anything is written
    for name, v, lo in (('--num-scenes', num_scenes, 1), ('--views-per-scene', views_per_scene, 1),
                        ('--seed', seed, 0), ('--workers', workers, 1)):
        check_int_at_least(name, v, lo)
    if boxes not in TAXONOMIES:
        raise ValueError(f'--boxes must be one of {sorted(TAXONOMIES)}, got {boxes!r}')
    if len(image_size) != 2 or min(image_size) < 8:
        raise ValueError(f'--image-size must be HxW with both >= 8, got {image_size!r}')
    if not split or osp.sep in split or split.startswith('.'):
        raise ValueError(f'--split must be a plain name such as train or val, got {split!r}')
    info_path = osp.join(out_dir, f'synthrooms_infos_{split}.pkl')
    prepare_output(info_path, overwrite)  # checks the folder and --overwrite first
    # hidden scene folders of a run of this split that was killed mid-scene
    import glob
    import shutil
    pattern = f'.tmp-{split}_' + '[0-9]' * 4 + '-*'
    for stale in glob.glob(osp.join(out_dir, 'posed_images', pattern)):
        shutil.rmtree(stale, ignore_errors=True)
    jobs = [(out_dir, f'{split}_{i:04d}', seed, i, views_per_scene, boxes, tuple(image_size),
             style, None if items is None else tuple(items)) for i in range(num_scenes)]
    infos = []
    bar = _progress(num_scenes, f'synthrooms {split}') if progress else None
    if workers > 1:
        import multiprocessing as mp
        with mp.get_context('spawn').Pool(workers, initializer=_worker_init) as pool:
            for info in pool.imap(_write_scene_star, jobs):
                infos.append(info)
                bar and bar.update()
    else:
        for job in jobs:
            infos.append(write_scene(*job))
            bar and bar.update()
    classes = TAXONOMIES[boxes]
    metainfo = dict(dataset='synthrooms', info_version='1.1', classes=list(classes),
                    categories={c: i for i, c in enumerate(classes)}, box_type_3d='depth',
                    with_yaw=boxes == 'oriented', boxes=boxes, seed=seed,
                    views_per_scene=views_per_scene, image_size=list(image_size))
    if spec is not None:  # v1's info files stay as they were
        metainfo.update(info_version='1.2', style=style, style_items=list(spec.items))
    atomic_dump_pickle(dict(metainfo=metainfo, data_list=infos), info_path)
    return info_path


def _worker_init():
    torch.set_num_threads(1)  # one scene per process; threads would only contend


class _progress:
    """A minimal text progress bar (stderr), one line updated in place."""

    def __init__(self, total, desc):
        import sys
        import time
        self.total, self.desc, self.n, self.t0, self.out = total, desc, 0, time.time(), sys.stderr
        self.time = time.time

    def update(self):
        self.n += 1
        el = self.time() - self.t0
        eta = el / self.n * (self.total - self.n)
        end = '\n' if self.n == self.total else ''
        self.out.write(f'\r{self.desc}: {self.n}/{self.total} scenes, {el:.0f}s elapsed, '
                       f'eta {eta:.0f}s' + end)
        self.out.flush()
