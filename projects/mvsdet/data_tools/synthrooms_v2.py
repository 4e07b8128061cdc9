"""SynthRooms v2: what real rooms vary in, and an out-of-distribution style family.

v2 keeps v1's exact ray cast against box parts (so depth, poses and boxes stay exact) and adds,
each behind one switch of :class:`Style` (``items``) so that its effect can be measured alone:

- ``materials``: 13 texture families (v1's noise, stripes, tiles and plain, plus wood grain,
  painted plaster, fabric weave, wallpaper, marble, concrete, checker, polka dots, terrazzo),
  colours drawn per family from HSV palettes, a Blinn-Phong highlight per material.
- ``light``: 1-3 lights of 2700-7500 K colour temperature, cast shadows (a 6-face shadow map per
  light, filtered over 4 taps), ambient occlusion at room edges and under objects on the floor,
  per-scene exposure and a per-frame auto-exposure that follows the frame's brightness.
- ``sensor``: vignetting, defocus blur, per-frame motion blur, signal-dependent noise and a JPEG
  quality, all drawn per scene.
- ``clutter``: unlabelled things (lamps, books, rugs, skirting; plants, monitors, radiators,
  cardboard boxes), so that "something is there" is not "a labelled object is there".
- ``shapes``: several templates per class (:mod:`.synthrooms_templates`) and wider proportions.
- ``rooms``: L-shaped rooms and alcoves (wall-textured blocks standing in the box room).
- ``cameras``: loops, sweeps and walks along one side, at 1.0-1.8 m with pitch and roll jitter.

``--style ood`` draws its texture families, light settings, clutter kinds and templates from
sets that ``--style v2`` never uses (``FAMILIES`` below); rooms, cameras and sensor effects are
shared. v1's world-axis randomisation (a random raw frame with ``axis_align_matrix``) is kept.
"""
import math
from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch

from .. import geometry
from ..classes import SHAPES, TAXONOMIES
from . import synthrooms as v1
from .synthrooms_templates import template_choices

ITEMS = ('materials', 'light', 'sensor', 'clutter', 'shapes', 'rooms', 'cameras')

# Texture families by the surfaces they may cover, for each style family. v1's four patterns
# come first, in v1's order, so v1 materials are v2 materials with no highlight.
TEXTURES = ('noise', 'stripes', 'tiles', 'plain', 'wood', 'plaster', 'fabric', 'wallpaper',
            'marble', 'concrete', 'checker', 'dots', 'terrazzo')
FAMILIES = {
    'id': dict(
        textures=dict(floor=('wood', 'tiles', 'noise', 'stripes'),
                      wall=('plain', 'plaster', 'wallpaper', 'noise', 'stripes'),
                      ceiling=('plain', 'plaster'),
                      object=('wood', 'plain', 'noise', 'stripes', 'tiles', 'fabric', 'plaster')),
        lights=('ceiling',),
        clutter=('lamp', 'books', 'rug', 'skirting')),
    'ood': dict(
        textures=dict(floor=('marble', 'concrete', 'checker', 'terrazzo'),
                      wall=('concrete', 'dots', 'marble'),
                      ceiling=('concrete',),
                      object=('marble', 'concrete', 'checker', 'dots', 'terrazzo')),
        lights=('lamps', 'window'),
        clutter=('plant', 'monitor', 'radiator', 'crate')),
}
ROOM_KINDS = ('box', 'L', 'alcove')
CAMERA_PATHS = ('loop', 'sweep', 'walk')


@dataclass(frozen=True)
class Style:
    """What a split draws from. ``family``: 'id' (``--style v2``) or 'ood' (``--style ood``);
    ``items``: the v2 additions that are on (the others behave as in v1)."""
    name: str
    family: str = 'id'
    items: Tuple[str, ...] = ITEMS

    def __post_init__(self):
        unknown = set(self.items) - set(ITEMS)
        if unknown or self.family not in FAMILIES:
            raise ValueError(f'style {self.name!r}: unknown items {sorted(unknown)} or family '
                             f'{self.family!r} (items: {ITEMS}, families: {sorted(FAMILIES)})')

    def on(self, item: str) -> bool:
        return item in self.items


STYLES = ('v1', 'v2', 'ood')


def get_style(name: str, items: Optional[Sequence[str]] = None) -> Optional[Style]:
    """``'v1'`` -> None (v1's generator, byte for byte); 'v2' | 'ood' -> a Style (all items, or
    only ``items``)."""
    if name not in STYLES:
        raise ValueError(f'--style must be one of {STYLES}, got {name!r}')
    if name == 'v1':
        return None
    return Style(name, 'id' if name == 'v2' else 'ood', tuple(ITEMS if items is None else items))


# ----------------------------------------------------------------------------------------------
# Materials
# ----------------------------------------------------------------------------------------------


@dataclass
class Materials2(v1.Materials):
    """v1's material parameters (``pattern`` indexes ``TEXTURES``) and v2's highlight and
    texture orientation, stacked over materials Q."""
    angle: torch.Tensor = None  # (Q,) rotation of the texture in its surface
    spec: torch.Tensor = None  # (Q,) highlight strength
    shininess: torch.Tensor = None  # (Q,) Blinn-Phong exponent


def _hsv(h, s, v):
    return cv2.cvtColor(np.float32([[[h * 360 % 360, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64)


def _palette(rng, family, kind):
    """Two colours for a material: the base and the pattern's second tone."""
    if family == 'wood':
        c1 = _hsv(rng.uniform(0.03, 0.11), rng.uniform(0.35, 0.75), rng.uniform(0.3, 0.8))
    elif family in ('marble', 'concrete'):
        c1 = _hsv(rng.random(), rng.uniform(0, 0.12), rng.uniform(0.45, 0.92))
    elif kind in ('wall', 'ceiling'):
        c1 = _hsv(rng.random(), rng.uniform(0, 0.35), rng.uniform(0.6, 0.95))
    elif kind == 'floor':
        c1 = _hsv(rng.random(), rng.uniform(0, 0.5), rng.uniform(0.25, 0.8))
    elif rng.random() < 0.5:  # objects: neutrals and saturated accents
        c1 = _hsv(rng.random(), rng.uniform(0, 0.2), rng.uniform(0.1, 0.95))
    else:
        c1 = _hsv(rng.random(), rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.95))
    if family in ('checker', 'dots', 'wallpaper', 'terrazzo') and rng.random() < 0.6:
        c2 = _hsv(rng.random(), rng.uniform(0, 0.7), rng.uniform(0.1, 0.9))  # a second hue
    else:
        c2 = np.clip(c1 * rng.uniform(0.3, 0.8) + rng.uniform(-0.1, 0.1, 3), 0.02, 1)
    return c1, c2


# family: (freq range per metre, contrast range, highlight strength range, shininess range)
_FAMILY_PARAMS = {
    'noise': ((6, 14), (0.35, 0.8), (0.0, 0.08), (8, 30)),
    'stripes': ((4, 12), (0.35, 0.8), (0.0, 0.1), (8, 30)),
    'tiles': ((2, 5), (0.35, 0.7), (0.15, 0.45), (30, 90)),
    'plain': ((3, 6), (0.03, 0.15), (0.0, 0.12), (8, 40)),
    'wood': ((4, 8), (0.3, 0.7), (0.05, 0.25), (15, 60)),
    'plaster': ((1.5, 4), (0.08, 0.25), (0.0, 0.03), (5, 10)),
    'fabric': ((25, 45), (0.25, 0.6), (0.0, 0.03), (5, 10)),
    'wallpaper': ((3, 8), (0.3, 0.7), (0.0, 0.06), (8, 20)),
    'marble': ((1.5, 4), (0.4, 0.8), (0.25, 0.6), (40, 120)),
    'concrete': ((3, 8), (0.2, 0.5), (0.0, 0.05), (5, 15)),
    'checker': ((2, 6), (0.6, 1.0), (0.1, 0.4), (20, 80)),
    'dots': ((4, 10), (0.5, 0.9), (0.0, 0.08), (8, 30)),
    'terrazzo': ((6, 14), (0.5, 0.9), (0.15, 0.4), (30, 90)),
}


def random_material(rng, kind: str, style: Style):
    """One material for a surface ``kind`` ('floor' | 'wall' | 'ceiling' | 'object')."""
    if not style.on('materials'):
        pattern, c1, c2, freq, contrast, lattice = v1._random_material(rng, kind)
        return pattern, c1, c2, freq, contrast, lattice, 0.0, 0.0, 1.0
    family = str(rng.choice(FAMILIES[style.family]['textures'][kind]))
    (f0, f1), (k0, k1), (s0, s1), (h0, h1) = _FAMILY_PARAMS[family]
    c1, c2 = _palette(rng, family, kind)
    angle = rng.integers(0, 2) * math.pi / 2 + (rng.uniform(-0.3, 0.3) if family == 'marble' else 0)
    return (TEXTURES.index(family), c1, c2, rng.uniform(f0, f1), rng.uniform(k0, k1),
            rng.random((v1.LATTICE, v1.LATTICE)), angle, rng.uniform(s0, s1), rng.uniform(h0, h1))


def _fbm(lat, mat, u, v, octaves=3):
    out, amp, norm = torch.zeros_like(u), 1.0, 0.0
    for o in range(octaves):
        s = 2.0 ** o
        out = out + amp * v1._value_noise(lat, mat, u * s + 5.1 * o, v * s + 2.7 * o)
        norm += amp
        amp *= 0.5
    return out / norm


def _pattern(name, lat, mat, u, v):
    """The pattern value t in [0, 1] of one family at scaled coordinates (u, v) (P,)."""
    vn = v1._value_noise
    if name in v1.PATTERNS:  # v1's own, in its order
        return v1.patterns(lat, mat, u, v)[v1.PATTERNS.index(name)]
    if name == 'wood':  # planks across v, grain along u, warped rings
        plank = torch.floor(v)
        warp = _fbm(lat, mat, u * 0.4, v * 2.0 + plank * 3.3)
        rings = torch.frac(v * 3.0 + 2.5 * warp + plank * 0.37)
        grain = 0.5 + 0.5 * torch.cos(rings * 2 * math.pi)
        seam = (torch.frac(v) < 0.03).float()
        return (0.6 * grain + 0.4 * vn(lat, mat, plank * 7.7, plank * 1.3)) * (1 - seam) + seam
    if name == 'plaster':
        return _fbm(lat, mat, u, v, 4)
    if name == 'fabric':
        weave = 0.5 + 0.25 * (torch.sin(u * 2 * math.pi) + torch.sin(v * 2 * math.pi))
        return 0.6 * weave + 0.4 * vn(lat, mat, u / 8, v / 8)
    if name == 'wallpaper':
        stripe = (torch.frac(u) < 0.35).float()
        fu, fv = torch.frac(u * 2) - 0.5, torch.frac(v * 2) - 0.5
        motif = torch.exp(-(fu * fu + fv * fv) / 0.02)
        return torch.maximum(0.7 * stripe, motif)
    if name == 'marble':
        s = torch.sin(2 * math.pi * (u + 3.0 * _fbm(lat, mat, u / 2, v / 2, 4)))
        return 0.75 * (1 - s.abs().pow(0.2)) + 0.25 * vn(lat, mat, u * 2, v * 2)
    if name == 'concrete':
        pores = (vn(lat, mat, u * 9.3, v * 9.3) > 0.82).float()
        return 0.7 * _fbm(lat, mat, u, v, 4) + 0.3 * pores
    if name == 'checker':
        c = torch.remainder(torch.floor(u) + torch.floor(v), 2)
        return 0.85 * c + 0.15 * vn(lat, mat, u * 4, v * 4)
    if name == 'dots':
        fu = torch.frac(u) - 0.5
        fv = torch.frac(v + 0.5 * torch.remainder(torch.floor(u), 2)) - 0.5
        return torch.clamp((0.09 - fu * fu - fv * fv) * 40, 0, 1)
    if name == 'terrazzo':
        chips = torch.clamp((vn(lat, mat, u, v) - 0.6) * 6, 0, 1)
        return chips * (0.4 + 0.6 * vn(lat, mat, u * 0.5 + 9.1, v * 0.5 + 3.7))
    raise KeyError(name)


def shade_albedo2(m: Materials2, mat: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Albedo of surface points: mat (P,) material ids, (u, v) (P,) metres -> (P, 3).

    Each family is evaluated on its own pixels only, so the cost is one family per pixel.
    """
    a = m.angle[mat]
    ca, sa = torch.cos(a), torch.sin(a)
    f = m.freq[mat]
    us, vs = (ca * u - sa * v) * f, (sa * u + ca * v) * f
    fam = m.pattern[mat]
    t = torch.zeros_like(u)
    for k in torch.unique(fam).tolist():
        idx = (fam == k).nonzero()[:, 0]
        t[idx] = _pattern(TEXTURES[k], m.lattice, mat[idx], us[idx], vs[idx])
    w = (t * m.contrast[mat]).unsqueeze(1)
    return m.color1[mat] * (1 - w) + m.color2[mat] * w


# ----------------------------------------------------------------------------------------------
# Light
# ----------------------------------------------------------------------------------------------


def _unit(x: torch.Tensor) -> torch.Tensor:
    """x / |x| over the last axis (torch's norm is slow on a trailing axis of 3)."""
    return x * torch.rsqrt((x * x).sum(-1, keepdim=True).clamp(min=1e-12))


def kelvin_rgb(kelvin: float, white: float = 5500.0, strength: float = 0.6) -> np.ndarray:
    """Relative RGB of a black body (Planck's law at 610 / 550 / 465 nm) as a camera white-
    balanced for ``white`` K sees it, its cast softened by ``strength`` (the camera's auto white
    balance takes out the rest); green = 1."""
    lam = np.array([610e-9, 550e-9, 465e-9])
    c2 = 1.4388e-2  # h c / k_B, m K
    planck = lambda t: lam ** -5 / (np.exp(c2 / (lam * t)) - 1)  # noqa: E731
    b = (planck(kelvin) / planck(white)) ** strength
    return b / b[1]


def _lights(rng, room, setting: str) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> positions (L, 3), colours x intensities (L, 3), ambient (3,) for a light setting."""
    Lx, Ly, Lz = room
    if setting == 'ceiling':  # 1-3 ceiling lights, warm to neutral
        n = int(rng.integers(1, 4))
        pos = [[*(rng.uniform(-0.35, 0.35, 2) * room[:2]), Lz - 0.2] for _ in range(n)]
        temp = rng.uniform(2700, 5000, n)
        power = rng.uniform(0.8, 1.5, n) * 2.2 / (0.6 + 0.55 * n)
    elif setting == 'lamps':  # 1-2 low lamps near the walls, cool
        n = int(rng.integers(1, 3))
        pos = [[*(rng.choice([-1, 1], 2) * rng.uniform(0.25, 0.4, 2) * room[:2]),
                rng.uniform(1.2, 1.7)] for _ in range(n)]
        temp = rng.uniform(5000, 7500, n)
        power = rng.uniform(0.7, 1.2, n) * 1.8 / (0.6 + 0.5 * n)
    elif setting == 'window':  # one strong daylight source near one wall and a dim fill
        ax = int(rng.integers(0, 2))
        p = np.zeros(3)
        p[ax] = rng.choice([-1, 1]) * (room[ax] / 2 - 0.25)
        p[1 - ax] = rng.uniform(-0.3, 0.3) * room[1 - ax]
        p[2] = rng.uniform(1.4, 2.0)
        pos = [p.tolist(), [0.0, 0.0, Lz - 0.2]]
        temp = np.array([rng.uniform(5500, 7500), rng.uniform(3000, 4500)])
        power = np.array([rng.uniform(1.6, 2.4), rng.uniform(0.2, 0.5)])
    else:
        raise KeyError(setting)
    col = np.stack([kelvin_rgb(t) for t in temp]) * np.asarray(power)[:, None]
    ambient = rng.uniform(0.12, 0.3) * (0.8 * kelvin_rgb(float(np.mean(temp))) + 0.2)
    return np.array(pos, dtype=np.float64), col, ambient


SHADOW_MAP = 128  # texels per cube face


def shadow_maps(scene: v1.Scene) -> Tuple[torch.Tensor, torch.Tensor]:
    """Depth cube maps of every light: (L, 6, S, S) camera z per face, and the faces' poses
    (L, 6, 4, 4)."""
    S = SHADOW_MAP
    K = geometry.cube_face_intrinsics(S)
    maps, poses = [], []
    for light in scene.lights[:, :3]:
        faces = geometry.cube_face_poses(light.double())
        poses.append(faces)
        maps.append(torch.stack([v1.cast_rays(scene, K, f, S, S)[2] for f in faces]))
    return torch.stack(maps), torch.stack(poses).float()


def shadow_lookup(maps: torch.Tensor, poses: torch.Tensor, pts: torch.Tensor,
                  cos: torch.Tensor) -> torch.Tensor:
    """Fraction of each light that reaches each point, percentage-closer filtered over 4 taps.

    Args:
        maps (L, 6, S, S), poses (L, 6, 4, 4) from :func:`shadow_maps`; pts (P, 3) room points;
        cos (L, P) cosine of each light's incidence (sets the slope-scaled depth bias).
    Returns:
        (L, P) in [0, 1].
    """
    L, _, S, _ = maps.shape
    out = []
    for li in range(L):
        face, uv, z = geometry.cube_map_project(pts, poses[li], S)
        z = z.clamp(min=1e-6)
        tan = (1 - cos[li] ** 2).clamp(min=0).sqrt() / cos[li].clamp(min=0.2)
        bias = 0.015 + z * (2.0 / S) * (0.7 + tan)
        flat = maps[li].reshape(-1)
        lit = torch.zeros_like(z)
        iu0, iv0, base = uv[:, 0].round().long(), uv[:, 1].round().long(), face * S * S
        for du in (-1, 1):  # 4 taps a texel either side: a penumbra of about 3 texels
            iu = (iu0 + du).clamp(0, S - 1)
            for dv in (-1, 1):
                iv = (iv0 + dv).clamp(0, S - 1)
                lit = lit + (z <= flat[base + iv * S + iu] + bias).float()
        out.append(lit / 4)
    return torch.stack(out)


def ambient_occlusion(scene: v1.Scene, srf: Dict) -> torch.Tensor:
    """(H, W) darkening at room edges and corners and on the floor around what stands on it."""
    pts, is_part, face = srf['pts'], srf['is_part'], srf['face']
    Lx, Ly, Lz = (float(x) for x in scene.room)
    d = torch.stack([pts[..., 0] + Lx / 2, Lx / 2 - pts[..., 0], pts[..., 1] + Ly / 2,
                     Ly / 2 - pts[..., 1], pts[..., 2], Lz - pts[..., 2]], -1).clamp(min=0)
    # a plane occludes a surface that meets it at an edge, not one parallel to it (a picture's
    # face, the plane's own points): weight each plane by 1 - |n . its normal|
    n = srf['normal'].abs()
    across = 1 - torch.stack([n[..., 0], n[..., 0], n[..., 1], n[..., 1], n[..., 2], n[..., 2]], -1)
    occ = (torch.exp(-d / 0.22) * across).sum(-1)
    ao = 1 - 0.3 * occ.clamp(max=1.5)
    fp = scene.footprints  # (F, 4) xy min / max of what stands on the floor
    if fp is not None and len(fp):
        floor = (~is_part) & (face == 4)
        p = pts[floor][:, None, :2]  # (P, 1, 2)
        dx = torch.maximum(fp[None, :, 0] - p[..., 0], p[..., 0] - fp[None, :, 2]).clamp(min=0)
        dy = torch.maximum(fp[None, :, 1] - p[..., 1], p[..., 1] - fp[None, :, 3]).clamp(min=0)
        near = torch.exp(-(dx * dx + dy * dy).sqrt() / 0.1).amax(1)
        ao[floor] = ao[floor] * (1 - 0.45 * near)
    return ao.clamp(0.35, 1)


# ----------------------------------------------------------------------------------------------
# Sensor
# ----------------------------------------------------------------------------------------------


def sensor_params(rng) -> Dict:
    """Per-scene camera character."""
    return dict(vignette=float(rng.uniform(0, 0.5)), defocus=float(rng.uniform(0, 1.2)),
                motion_prob=float(rng.uniform(0, 0.4)), read_noise=float(rng.uniform(0.002, 0.015)),
                shot_noise=float(rng.uniform(0.002, 0.02)), jpeg_quality=int(rng.integers(55, 96)))


def _line_kernel(length: float, angle: float) -> np.ndarray:
    k = int(2 * math.ceil(length / 2) + 1)
    ker = np.zeros((k, k), np.float32)
    for t in np.linspace(-length / 2, length / 2, 4 * k):
        x, y = k // 2 + t * math.cos(angle), k // 2 + t * math.sin(angle)
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                          (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            if 0 <= x0 + dx < k and 0 <= y0 + dy < k:
                ker[y0 + dy, x0 + dx] += w
    return ker / ker.sum()


def apply_sensor(rgb: np.ndarray, p: Dict, rng) -> np.ndarray:
    """Linear (H, W, 3) float32 image -> the camera's: vignetting, blur, noise. ``rng`` is the
    frame's own stream."""
    H, W = rgb.shape[:2]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    img = rgb * (1 - p['vignette'] * r2)[..., None]
    if p['defocus'] > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), p['defocus'], borderType=cv2.BORDER_REFLECT)
    if rng.random() < p['motion_prob']:
        ker = _line_kernel(rng.uniform(1.5, 5.0), rng.uniform(0, math.pi))
        img = cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)
    sigma = np.sqrt(p['read_noise'] ** 2 + p['shot_noise'] * np.clip(img, 0, None))
    img = img + sigma * rng.standard_normal(img.shape).astype(np.float32)
    return img


# ----------------------------------------------------------------------------------------------
# Clutter: unlabelled things, as parts in the frame of their footprint (origin at bottom centre)
# ----------------------------------------------------------------------------------------------
_P = v1._part


def _c_lamp(rng):
    if rng.random() < 0.5:  # floor lamp
        h = rng.uniform(1.3, 1.7)
        r = rng.uniform(0.16, 0.25)
        return [_P(-0.14, 0.14, -0.14, 0.14, 0, 0.03, 1), _P(-0.015, 0.015, -0.015, 0.015, 0.03, h - 0.3, 1),
                _P(-r, r, -r, r, h - 0.32, h, 0)], 'floor'
    h = rng.uniform(0.35, 0.55)
    return [_P(-0.07, 0.07, -0.07, 0.07, 0, 0.03, 1), _P(-0.012, 0.012, -0.012, 0.012, 0.03, h - 0.18, 1),
            _P(-0.12, 0.12, -0.12, 0.12, h - 0.2, h, 0)], 'top'


def _c_books(rng):
    parts, z = [], 0.0
    for i in range(int(rng.integers(2, 7))):
        w, dd, t = rng.uniform(0.14, 0.25), rng.uniform(0.18, 0.3), rng.uniform(0.015, 0.05)
        o = rng.uniform(-0.02, 0.02, 2)
        parts.append(_P(o[0] - w / 2, o[0] + w / 2, o[1] - dd / 2, o[1] + dd / 2, z, z + t, i % 5))
        z += t
    return parts, 'top' if rng.random() < 0.7 else 'floor'


def _c_rug(rng):
    a, b = rng.uniform(0.8, 2.4), rng.uniform(0.6, 1.8)
    return [_P(-a / 2, a / 2, -b / 2, b / 2, 0, 0.008, 0)], 'rug'


FOLIAGE = 5  # the clutter material slot after the five object ones: a green


def _c_plant(rng):
    r, h = rng.uniform(0.1, 0.2), rng.uniform(0.2, 0.4)
    parts = [_P(-r, r, -r, r, 0, h, 1), _P(-0.015, 0.015, -0.015, 0.015, h, h + 0.25, 2)]
    for _ in range(int(rng.integers(4, 9))):  # leafy clumps around the stem
        c = rng.uniform(-0.25, 0.25, 2)
        s = rng.uniform(0.06, 0.16, 3)
        z = h + rng.uniform(0.1, 0.6)
        parts.append(_P(c[0] - s[0], c[0] + s[0], c[1] - s[1], c[1] + s[1], z - s[2], z + s[2],
                        FOLIAGE))
    return parts, 'floor'


def _c_monitor(rng):
    w, h = rng.uniform(0.45, 0.7), rng.uniform(0.28, 0.42)
    return [_P(-0.1, 0.1, -0.08, 0.08, 0, 0.015, 1), _P(-0.02, 0.02, 0.0, 0.03, 0.015, 0.12, 1),
            _P(-w / 2, w / 2, -0.03, 0.0, 0.1, 0.1 + h, 0)], 'top'


def _c_radiator(rng):
    w, h = rng.uniform(0.6, 1.4), rng.uniform(0.4, 0.65)
    z0 = rng.uniform(0.1, 0.2)
    parts = [_P(-w / 2, w / 2, -0.02, 0.0, z0, z0 + h, 0)]
    n = int(w / 0.06)
    for i in range(n):  # vertical fins
        x = -w / 2 + (i + 0.5) * w / n
        parts.append(_P(x - 0.015, x + 0.015, -0.08, -0.02, z0 + 0.02, z0 + h - 0.02, 0))
    return parts, 'wall'


def _c_crate(rng):
    parts, z = [], 0.0
    for i in range(int(rng.integers(1, 4))):
        s = rng.uniform(0.25, 0.55, 3) * [1, 1, 0.7]
        o = rng.uniform(-0.03, 0.03, 2)
        parts.append(_P(o[0] - s[0] / 2, o[0] + s[0] / 2, o[1] - s[1] / 2, o[1] + s[1] / 2,
                        z, z + s[2], i % 3))
        z += s[2]
    return parts, 'floor'


CLUTTER = {'lamp': _c_lamp, 'books': _c_books, 'rug': _c_rug, 'plant': _c_plant,
           'monitor': _c_monitor, 'radiator': _c_radiator, 'crate': _c_crate}
TOP_SURFACES = ('table', 'desk', 'counter', 'cabinet', 'dishwasher', 'washer')
# the ARKitScenes taxonomy labels monitors (tv_monitor): an unlabelled one would contradict it
NOT_CLUTTER_FOR = {'oriented': ('monitor',)}


# ----------------------------------------------------------------------------------------------
# Scenes
# ----------------------------------------------------------------------------------------------


def _parts_aabb(parts, center, yaw):
    """World AABB (lo, hi) of parts placed at ``center`` with ``yaw``."""
    pts = np.array([v1.to_room((pc[0] + sx * ph[0], pc[1] + sy * ph[1], 0.0), center, yaw)[:2]
                    for pc, ph, _ in parts for sx in (-1, 1) for sy in (-1, 1)])
    zs = [p[0][2] - p[1][2] for p in parts] + [p[0][2] + p[1][2] for p in parts]
    return (np.array([*pts.min(0), center[2] + min(zs)]), np.array([*pts.max(0), center[2] + max(zs)]))


def _architecture(rng, room, kind):
    """Wall-textured blocks that make a box room an L or give it an alcove: [(lo, hi)]."""
    Lx, Ly, Lz = room
    if kind == 'L':  # one corner of the box is solid
        a, b = rng.uniform(0.22, 0.38) * Lx, rng.uniform(0.22, 0.38) * Ly
        sx, sy = rng.choice([-1, 1], 2)
        x = sorted([sx * Lx / 2, sx * (Lx / 2 - a)])
        y = sorted([sy * Ly / 2, sy * (Ly / 2 - b)])
        return [(np.array([x[0], y[0], 0]), np.array([x[1], y[1], Lz]))]
    if kind == 'alcove':  # two piers standing out of one wall, a recess between them
        ax = int(rng.integers(0, 2))  # the wall is normal to this axis
        along = room[1 - ax]
        depth, pier = rng.uniform(0.3, 0.6), rng.uniform(0.25, 0.5)
        gap = min(rng.uniform(1.0, 2.0), along - 2 * pier - 0.6)
        if gap < 0.6:
            return []
        side = rng.choice([-1, 1])
        t0 = rng.uniform(-along / 2 + 0.3, along / 2 - 0.3 - gap - 2 * pier)
        blocks = []
        for s0 in (t0, t0 + pier + gap):
            lo, hi = np.zeros(3), np.zeros(3)
            w = sorted([side * room[ax] / 2, side * (room[ax] / 2 - depth)])
            lo[ax], hi[ax] = w
            lo[1 - ax], hi[1 - ax] = s0, s0 + pier
            hi[2] = Lz
            blocks.append((lo, hi))
        return blocks
    return []


# The yaw that turns an object's back (+y local) to wall 0: -x, 1: +x, 2: -y, 3: +y, its front
# (-y local) into the room. (v1 turns the x walls' objects the other way, to face the wall.)
WALL_YAW = {0: math.pi / 2, 1: -math.pi / 2, 2: math.pi, 3: 0.0}


def build_scene(rs: Dict[str, np.random.Generator], boxes: str, style: Style) -> v1.Scene:
    """Sample a v2 room, its labelled objects, its clutter and its lights.

    ``rs``: the scene's streams (:func:`scene_streams`). Each aspect draws from its own, so that
    switching one item changes that aspect and leaves the others' draws as they were.
    """
    rng, mrng, srng = rs['layout'], rs['materials'], rs['shapes']
    classes = TAXONOMIES[boxes]
    fam = FAMILIES[style.family]
    record = dict(style=style.name, items=list(style.items))
    Lx, Ly = rng.uniform(3.0, 7.0, size=2)
    Lz = rng.uniform(2.5, 3.0)
    room = np.array([Lx, Ly, Lz])
    mats = [random_material(mrng, k, style) for k in ('wall', 'wall', 'wall', 'wall', 'floor', 'ceiling')]
    if mrng.random() < 0.6:
        mats[1] = mats[2] = mats[3] = mats[0]
    parts, placed, objects, footprints = [], [], [], []
    kind = str(rs['rooms'].choice(ROOM_KINDS, p=[0.4, 0.35, 0.25])) if style.on('rooms') else 'box'
    record['room'] = kind
    for lo, hi in _architecture(rs['rooms'], room, kind):
        c, h = (lo + hi) / 2, (hi - lo) / 2
        parts.append((c, h, 0.0, 0, -1))  # the -x wall's material: an L's inner walls match
        placed.append((lo, hi))
        footprints.append([lo[0], lo[1], hi[0], hi[1]])
    arch = list(placed)
    weights = np.array([SHAPES[c][4] for c in classes])
    weights = weights / weights.sum()
    n_target = int(rng.integers(4, 16))
    used_templates = set()
    attempts = 0
    jitter = (0.7, 1.3) if style.on('shapes') else (0.8, 1.2)
    while len(objects) < n_target and attempts < 400:
        attempts += 1
        label = int(rng.choice(len(classes), p=weights))
        name = classes[label]
        if sum(o['label'] == label for o in objects) >= (6 if name in ('chair', 'stool') else 2):
            continue
        template, mean, placement, mount, _ = SHAPES[name]
        u = rng.random(4)  # proportions: the same draws whatever range ``shapes`` sets
        dims = np.array(mean) * (jitter[0] + (jitter[1] - jitter[0]) * u[:3])
        if placement == 'mounted':
            dims[1] = mean[1] * ((0.7 + 0.8 * u[3]) if style.on('shapes') else (0.9 + 0.2 * u[3]))
        dims[2] = min(dims[2], Lz - 0.1 - (mount[1] if mount else 0))
        pose = v1.place_object(rng, dims, placement, mount, room, boxes, placed, WALL_YAW)
        if pose is None:
            continue
        center, yaw, lo, hi = pose
        z0 = center[2]
        fns = template_choices(template, style.family) if style.on('shapes') else (v1.TEMPLATES[template],)
        fn = fns[int(srng.integers(0, len(fns)))]
        used_templates.add(fn.__name__[3:])
        placed.append((lo, hi))
        if z0 < 0.05:
            footprints.append([lo[0], lo[1], hi[0], hi[1]])
        m0 = len(mats)
        mats += [random_material(mrng, 'object', style) for _ in range(5)]
        for (pc, ph, slot) in fn(dims, srng):
            parts.append((v1.to_room(pc, center, yaw), ph, yaw, m0 + min(slot, 4), len(objects)))
        objects.append(dict(name=name, label=label, center=center + np.array([0, 0, dims[2] / 2]),
                            dims=dims, yaw=yaw, top=float(z0 + dims[2]), lo=lo, hi=hi))
    record['templates'] = sorted(used_templates)
    record['clutter'] = _place_clutter(rs['clutter'], rs['clutter_materials'], style, boxes, room,
                                       objects, placed, arch, parts, footprints,
                                       mats) if style.on('clutter') else []
    rng = rs['light']
    if style.on('light'):
        setting = str(rng.choice(fam['lights']))
        pos, col, ambient = _lights(rng, room, setting)
        for _ in range(20):  # a light inside a part would be black: move it out
            inside = [any(np.all(p > lo - 0.05) and np.all(p < hi + 0.05) for lo, hi in placed) for p in pos]
            if not any(inside):
                break
            for i, bad in enumerate(inside):
                if bad:
                    pos[i, :2] = rng.uniform(-0.35, 0.35, 2) * room[:2]
        record['lights'] = setting
        lights = np.c_[pos, col.mean(1)]
    else:
        lights = np.array([[*(rng.uniform(-0.35, 0.35, 2) * room[:2]), Lz - 0.2, rng.uniform(0.8, 1.4)]
                           for _ in range(int(rng.integers(2, 4)))])
        col, ambient = np.repeat(lights[:, 3:], 3, 1), np.full(3, 0.28)
        record['lights'] = 'v1'
    record['textures'] = sorted({TEXTURES[int(m[0])] for m in mats})
    f32 = lambda x: torch.as_tensor(np.array(x), dtype=torch.float32)  # noqa: E731
    return v1.scene_from_parts(room, parts, range(6), v1._stack_materials(mats, Materials2), lights,
                               objects, light_rgb=f32(col), ambient=f32(ambient),
                               footprints=f32(footprints).reshape(-1, 4), blocks=placed,
                               record=record)


def _place_clutter(rng, mrng, style, boxes, room, objects, placed, arch, parts, footprints, mats):
    """Add unlabelled clutter parts (instance -1); ``rng`` places them, ``mrng`` draws their
    materials. Returns the kinds placed."""
    kinds = [k for k in FAMILIES[style.family]['clutter'] if k not in NOT_CLUTTER_FOR.get(boxes, ())]
    Lx, Ly, Lz = room
    placed_kinds = set()
    m0 = len(mats)
    mats += [random_material(mrng, 'object', style) for _ in range(5)]
    leaf = list(random_material(mrng, 'object', style))
    leaf[1] = _hsv(mrng.uniform(0.22, 0.4), mrng.uniform(0.4, 0.8), mrng.uniform(0.25, 0.6))
    leaf[2] = np.clip(leaf[1] * mrng.uniform(0.4, 0.8), 0.02, 1)
    mats.append(tuple(leaf))

    def add(local, center, yaw):
        for (pc, ph, slot) in local:
            parts.append((v1.to_room(pc, center, yaw), np.array(ph), yaw, m0 + min(slot, FOLIAGE), -1))

    if 'skirting' in kinds:  # boards along the walls, broken where something sits on the floor
        h, t = rng.uniform(0.06, 0.12), rng.uniform(0.01, 0.018)
        for wall in range(4):
            along = Ly if wall < 2 else Lx
            cuts = []
            for lo, hi in placed:
                if lo[2] > 0.15:
                    continue
                a = (lo[1], hi[1]) if wall < 2 else (lo[0], hi[0])
                n = lo[0] if wall == 0 else (hi[0] if wall == 1 else (lo[1] if wall == 2 else hi[1]))
                wall_pos = {0: -Lx / 2, 1: Lx / 2, 2: -Ly / 2, 3: Ly / 2}[wall]
                if abs(n - wall_pos) < 0.05 + t:
                    cuts.append(a)
            x = -along / 2
            for a0, a1 in sorted(cuts) + [(along / 2, along / 2)]:
                if a0 - x > 0.1:
                    seg = [x, min(a0, along / 2)]
                    if wall == 0:
                        lo, hi = [-Lx / 2, seg[0], 0], [-Lx / 2 + t, seg[1], h]
                    elif wall == 1:
                        lo, hi = [Lx / 2 - t, seg[0], 0], [Lx / 2, seg[1], h]
                    elif wall == 2:
                        lo, hi = [seg[0], -Ly / 2, 0], [seg[1], -Ly / 2 + t, h]
                    else:
                        lo, hi = [seg[0], Ly / 2 - t, 0], [seg[1], Ly / 2, h]
                    lo, hi = np.array(lo), np.array(hi)
                    parts.append(((lo + hi) / 2, (hi - lo) / 2, 0.0, m0, -1))
                x = max(x, a1)
        placed_kinds.add('skirting')
    others = [k for k in kinds if k != 'skirting']
    for _ in range(int(rng.integers(3, 11))):
        kind = str(rng.choice(others))
        local, where = CLUTTER[kind](rng)
        for _try in range(15):
            yaw = rng.uniform(-math.pi, math.pi) if where != 'wall' else 0.0
            if where == 'top':
                hosts = [o for o in objects if o['name'] in TOP_SURFACES and o['top'] < 1.3]
                if not hosts:
                    break
                o = hosts[int(rng.integers(0, len(hosts)))]
                lo, hi = o['lo'], o['hi']
                xy = rng.uniform(lo[:2] + 0.15, np.maximum(hi[:2] - 0.15, lo[:2] + 0.16))
                center = np.array([xy[0], xy[1], o['top']])
            elif where == 'wall':
                wall = int(rng.integers(0, 4))
                yaw = WALL_YAW[wall]
                along = Ly if wall < 2 else Lx
                tt = rng.uniform(-along / 2 + 0.8, along / 2 - 0.8)
                xy = {0: (-Lx / 2 + 0.001, tt), 1: (Lx / 2 - 0.001, tt), 2: (tt, -Ly / 2 + 0.001),
                      3: (tt, Ly / 2 - 0.001)}[wall]
                center = np.array([xy[0], xy[1], 0.0])
            else:
                xy = rng.uniform(-room[:2] / 2 + 0.35, room[:2] / 2 - 0.35)
                center = np.array([xy[0], xy[1], 0.0])
            lo, hi = _parts_aabb(local, center, yaw)
            if np.any(lo[:2] < -room[:2] / 2 - 1e-6) or np.any(hi[:2] > room[:2] / 2 + 1e-6):
                continue
            if where == 'rug':  # under furniture is fine, but not through the architecture
                if any(v1._rect_overlap((lo, hi), b, 0.0) for b in arch):
                    continue
            elif where == 'top':
                if any(v1._rect_overlap((lo, hi), b) for b in placed if b[0][2] >= center[2] - 0.01):
                    continue
            elif any(v1._rect_overlap((lo, hi), b) for b in placed):
                continue
            if where == 'floor' and hi[2] > 1.0 and np.all(np.abs(center[:2]) < room[:2] / 2 - 1.2):
                continue  # tall things keep to the walls, as tall furniture does: cameras pass
            add(local, center, yaw)
            if where != 'rug':
                placed.append((lo, hi))
            if where == 'floor':
                footprints.append([lo[0], lo[1], hi[0], hi[1]])
            placed_kinds.add(kind)
            break
    return sorted(placed_kinds)


def sample_trajectory(rng: np.random.Generator, scene: v1.Scene, n_views: int,
                      style: Style) -> Tuple[torch.Tensor, str]:
    """Camera-to-room poses (V, 4, 4) float64 and the path kind, keeping every camera at least
    0.25 m from anything solid."""
    if not style.on('cameras'):
        return v1.sample_trajectory(rng, scene, n_views), 'v1'
    Lx, Ly, Lz = scene.room
    t = np.linspace(0, 1, n_views)
    for attempt in range(30):
        kind = str(rng.choice(CAMERA_PATHS))
        ph = rng.uniform(0, 2 * math.pi, size=8)
        wob = lambda k, amp, fr: amp * np.sin(fr * 2 * math.pi * t + ph[k])  # noqa: E731
        height = rng.uniform(1.0, 1.8) + wob(2, rng.uniform(0.02, 0.15), 1.1)
        if kind == 'loop':
            rx = min(max(0.25, Lx / 2 - 1.2), 0.45 * Lx / 2 + 0.3)
            ry = min(max(0.25, Ly / 2 - 1.2), 0.45 * Ly / 2 + 0.3)
            theta = rng.uniform(0, 2 * math.pi) + rng.uniform(1.6, 2.0) * math.pi * t * rng.choice([-1, 1])
            eye_xy = np.stack([rx * np.cos(theta), ry * np.sin(theta)], 1)
            look = theta + math.pi + wob(3, 0.35, 0.9)
        elif kind == 'sweep':  # stand near a wall, pan across the room and back
            ang0 = rng.uniform(0, 2 * math.pi)
            base = np.array([math.cos(ang0) * (Lx / 2 - 1.0), math.sin(ang0) * (Ly / 2 - 1.0)])
            base = np.clip(base, -room_half(scene) + 0.6, room_half(scene) - 0.6)
            step = rng.uniform(0.3, 1.0)
            eye_xy = base + np.stack([wob(0, step, 0.5), wob(1, step, 0.5)], 1)
            face = math.atan2(-base[1], -base[0])
            look = face + rng.uniform(0.6, 1.1) * np.sin(2 * math.pi * t * rng.uniform(0.5, 1.0) + ph[4])
        else:  # walk along one side of the room, looking across it
            ax = int(rng.integers(0, 2))
            side = rng.choice([-1, 1])
            off = scene.room[ax] / 2 - rng.uniform(0.7, 1.2)
            span = scene.room[1 - ax] / 2 - 0.7
            s = (np.linspace(-span, span, n_views) * rng.choice([-1, 1]) + wob(0, 0.05, 1.3))
            eye_xy = np.zeros((n_views, 2))
            eye_xy[:, ax], eye_xy[:, 1 - ax] = side * max(off, 0.3) + wob(1, 0.05, 1.7), s
            face = math.atan2(-side, 0) if ax == 1 else (0.0 if side < 0 else math.pi)
            look = face + wob(3, rng.uniform(0.3, 0.7), rng.uniform(0.6, 1.2))
        eye = np.c_[eye_xy, np.clip(height, 1.0, 1.8)]
        if not _clear(eye, scene.blocks, 0.25) or np.any(np.abs(eye[:, :2]) > room_half(scene) - 0.25):
            continue
        dist = 0.6 * min(Lx, Ly)
        target = np.stack([eye[:, 0] + dist * np.cos(look), eye[:, 1] + dist * np.sin(look),
                           rng.uniform(0.4, 1.0) + wob(5, rng.uniform(0.1, 0.3), 1.4)], 1)
        roll = rng.uniform(0.02, 0.08)
        up = np.stack([wob(6, roll, 0.7), wob(7, roll, 0.9), np.ones(n_views)], 1)
        poses = geometry.look_at(torch.as_tensor(eye), torch.as_tensor(target), torch.as_tensor(up))
        return poses, kind
    return v1.sample_trajectory(rng, scene, n_views), 'v1'  # a room too crowded for any path


def room_half(scene):
    return np.asarray(scene.room[:2]) / 2


def _clear(eye, blocks, margin):
    for lo, hi in blocks:
        inside = np.all((eye > lo - margin) & (eye < hi + margin), axis=1)
        if inside.any():
            return False
    return True


def render_view(scene: v1.Scene, K: torch.Tensor, cam2room: torch.Tensor, H: int, W: int,
                exposure: float, style: Style, sensor: Optional[Dict], frame_rng,
                shadows=None) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast and shade one v2 view. Returns rgb (H, W, 3) uint8, depth (H, W) float32 camera z,
    inst (H, W) int64 (-1 for room surfaces, architecture and clutter)."""
    o, dirs, depth, part, axis, side = v1.cast_rays(scene, K, cam2room, H, W)
    srf = v1.surface_at(scene, o, dirs, depth, part, axis, side)
    pts, n, mat = srf['pts'], srf['normal'], srf['mat']
    m = scene.materials
    albedo = shade_albedo2(m, mat.reshape(-1), srf['u'].reshape(-1), srf['v'].reshape(-1)).reshape(H, W, 3)
    P = pts.reshape(-1, 3)
    nn = n.reshape(-1, 3)
    view = -_unit(dirs.reshape(-1, 3))
    to_l = scene.lights[:, None, :3] - P[None]  # (L, P, 3)
    dist2 = (to_l ** 2).sum(-1)
    ldir = to_l / dist2.sqrt().clamp(min=1e-6)[..., None]
    cos = (ldir * nn[None]).sum(-1).clamp(min=0)  # (L, P)
    fall = 1 / (1 + 0.12 * dist2)
    if style.on('light'):
        vis = shadow_lookup(*shadows, P, cos)
        half = _unit(ldir + view[None])
        nh = (half * nn[None]).sum(-1).clamp(min=0)
        spec_w = m.spec[mat.reshape(-1)][None] * nh.pow(m.shininess[mat.reshape(-1)][None]) * (cos > 0)
        diffuse = torch.einsum('lp,lc->pc', vis * cos * fall, scene.light_rgb)
        spec = torch.einsum('lp,lc->pc', vis * spec_w * fall, scene.light_rgb)
        ao = ambient_occlusion(scene, srf).reshape(-1, 1)
        lin = albedo.reshape(-1, 3) * (scene.ambient * ao + diffuse) + spec
        lin = lin.reshape(H, W, 3)
        # auto-exposure: halfway towards a mid-grey frame mean, then the scene's own drift
        mean = float(lin.mean())
        lin = lin * exposure * min(max((0.42 / max(mean, 1e-3)) ** 0.5, 0.6), 1.8)
    else:
        light = 0.28 + torch.einsum('lp,l->p', cos * fall, scene.lights[:, 3])
        lin = albedo * light.reshape(H, W, 1) * exposure
    img = lin.numpy().astype(np.float32)
    if sensor is not None:
        img = apply_sensor(img, sensor, frame_rng)
    rgb8 = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    is_part = srf['is_part']
    inst = torch.where(is_part, scene.part_inst[part.clamp(min=0)], torch.full_like(part, -1))
    return rgb8, depth.numpy().astype(np.float32), inst.numpy()


def frame_rng(seed: int, index: int, frame: int) -> np.random.Generator:
    """A frame's own stream (sensor noise, motion blur): independent of which frames render."""
    return np.random.default_rng([int(seed), int(index), int(frame), 0x5E45])


STREAMS = ('layout', 'materials', 'shapes', 'rooms', 'clutter', 'clutter_materials', 'light',
           'cameras', 'sensor', 'annotation')


def scene_streams(seed: int, index: int) -> Dict[str, np.random.Generator]:
    """The scene's own random streams, one per aspect: independent of generation order and
    worker count, and of which v2 items are on."""
    return {k: np.random.default_rng([int(seed), int(index), 0x5EED, 2, i])
            for i, k in enumerate(STREAMS)}


def generate(seed: int, index: int, n_views: int, boxes: str, image_size, frames, style: Style):
    """v2's part of :func:`synthrooms.generate_scene`: the scene, cameras and rendered frames, and
    the stream that draws the annotation frame."""
    H, W = image_size
    rs = scene_streams(seed, index)
    scene = build_scene(rs, boxes, style)
    crng = rs['cameras']
    cam2room, path = sample_trajectory(crng, scene, n_views, style)
    scene.record['camera'] = path
    f = crng.uniform(0.8, 1.0) * W if style.on('cameras') else crng.uniform(0.85, 0.95) * W
    K = torch.tensor([[f, 0, (W - 1) / 2 + crng.uniform(-2, 2)],
                      [0, f, (H - 1) / 2 + crng.uniform(-2, 2)], [0, 0, 1]], dtype=torch.float64)
    lrng = rs['light']
    ph = lrng.uniform(0, 2 * math.pi, 2)
    if style.on('light'):  # a per-scene exposure and a drift of two periods
        e = np.linspace(0, 1, n_views)
        base, slow = lrng.uniform(0.8, 1.25), lrng.uniform(0.03, 0.12)  # (the draws' order)
        slow_f, fast = lrng.uniform(2, 5), lrng.uniform(0.0, 0.06)
        fast_f = lrng.uniform(10, 25)
        exposure = base * (1 + slow * np.sin(e * slow_f + ph[0]) + fast * np.sin(e * fast_f + ph[1]))
    else:
        exposure = 1 + 0.08 * np.sin(np.linspace(0, lrng.uniform(2, 5), n_views) + ph[0])
    sensor = sensor_params(rs['sensor']) if style.on('sensor') else None
    scene.record['jpeg_quality'] = sensor['jpeg_quality'] if sensor else 92
    shadows = shadow_maps(scene) if style.on('light') else None
    frames = range(n_views) if frames is None else [int(v) for v in frames]
    out = [render_view(scene, K, cam2room[v], H, W, float(exposure[v]), style, sensor,
                       frame_rng(seed, index, v), shadows) for v in frames]
    rgb, depth, inst = (np.stack(x) for x in zip(*out))
    return scene, K, cam2room[list(frames)], rgb, depth, inst, rs['annotation']
