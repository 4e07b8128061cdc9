"""SynthRooms v2 part templates: the alternatives to v1's one template per class.

Each template has v1's contract: ``fn(d, rng)`` returns parts ``(centre, half-size, material
slot)`` in the object frame (x along the front, y from front (-) to back (+), z up, origin at the
bottom centre), and the parts' union spans exactly ``[-dx/2, dx/2] x [-dy/2, dy/2] x [0, dz]``,
so the object's box is the union's. Material slots are 0-4 (five materials per object).

``VARIANTS[template] = (in_distribution, out_of_distribution)``: v2's in-distribution splits draw
among v1's template and the first tuple; ``--style ood`` draws only from the second, which no
other style uses.
"""
from .synthrooms import TEMPLATES, _legs, _part


def _books(parts, x0, x1, y0, y1, z, gap, rng, fill=0.8):
    """A row of books of random widths and heights on a shelf board at height z."""
    x = x0 + 0.01
    while True:
        bw = float(rng.uniform(0.03, 0.09))
        if x + bw > x1 - 0.01:
            break
        if rng.random() < fill:
            bh = float(rng.uniform(0.5, 0.9)) * gap
            parts.append(_part(x, x + bw, y0, y1, z, z + bh, 2 + int(rng.integers(0, 3))))
        x += bw + 0.002


# ---- in-distribution alternatives ------------------------------------------------------------

def _t_table_pedestal(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = rng.uniform(0.03, 0.05)
    c = min(0.07, 0.3 * X)
    return [_part(-X, X, -Y, Y, Z - top, Z, 0), _part(-c, c, -c, c, 0.04, Z - top, 1),
            _part(-0.55 * X, 0.55 * X, -0.55 * Y, 0.55 * Y, 0, 0.04, 1)]


def _t_chair_panel(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    seat_z = min(rng.uniform(0.42, 0.5), 0.6 * Z)
    return [_part(-X + 0.04, X - 0.04, -Y, Y, seat_z - 0.05, seat_z, 0),
            _part(-X + 0.04, X - 0.04, Y - 0.05, Y, seat_z, Z, 0),
            _part(-X, -X + 0.04, -Y, Y, 0, seat_z + 0.15, 1),
            _part(X - 0.04, X, -Y, Y, 0, seat_z + 0.15, 1)]


def _t_cabinet_drawers(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y + 0.02, Y, 0, Z, 0)]
    n = int(rng.integers(3, 6))
    h = (Z - 0.06) / n
    for i in range(n):
        z0 = 0.04 + i * h
        parts.append(_part(-X + 0.015, X - 0.015, -Y + 0.005, -Y + 0.02, z0 + 0.008, z0 + h - 0.008, 1))
        parts.append(_part(-0.12, 0.12, -Y, -Y + 0.005, z0 + 0.6 * h, z0 + 0.6 * h + 0.02, 2))
    return parts


def _t_shelf_cubby(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t = 0.03
    parts = [_part(-X, -X + t, -Y, Y, 0, Z, 0), _part(X - t, X, -Y, Y, 0, Z, 0),
             _part(-X, X, Y - 0.01, Y, 0, Z, 1)]
    cols = int(rng.integers(2, 4))
    rows = int(rng.integers(2, 5))
    for i in range(1, cols):
        x = -X + 2 * X * i / cols
        parts.append(_part(x - t / 2, x + t / 2, -Y, Y - 0.01, 0, Z, 0))
    for j in range(rows + 1):
        z = j * (Z - t) / rows
        parts.append(_part(-X + t, X - t, -Y, Y - 0.01, z, z + t, 0))
        if j < rows:
            for i in range(cols):
                if rng.random() < 0.6:
                    x0 = -X + 2 * X * i / cols + t
                    _books(parts, x0, x0 + 2 * X / cols - 1.5 * t, -Y + 0.04, Y - 0.02, z + t,
                           (Z - t) / rows - t, rng)
    return parts


def _t_door_panels(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    a = rng.uniform(0.05, 0.09)  # architrave width
    parts = [_part(-X, -X + a, -Y, Y, 0, Z, 1), _part(X - a, X, -Y, Y, 0, Z, 1),
             _part(-X, X, -Y, Y, Z - a, Z, 1),
             _part(-X + a, X - a, -Y + 0.03, Y, 0, Z - a, 0)]
    w, h = X - a, Z - a
    for sx in (-1, 1):
        for z0, z1 in ((0.12 * h, 0.45 * h), (0.55 * h, 0.92 * h)):
            xa, xb = sorted((sx * 0.12 * w, sx * 0.85 * w))
            parts.append(_part(xa, xb, -Y + 0.02, -Y + 0.03, z0, z1, 3))
    kx = X - a - 0.08 if rng.random() < 0.5 else -X + a + 0.08
    parts.append(_part(kx - 0.03, kx + 0.03, -Y + 0.005, -Y + 0.02, 0.95, 1.05, 2))
    parts.append(_part(kx - 0.008, kx + 0.008, -Y, -Y + 0.005, 0.98, 1.02, 2))
    return parts


def _t_window_grid(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    f, s = rng.uniform(0.04, 0.07), rng.uniform(0.03, 0.05)
    parts = [_part(-X, X, -Y, Y, 0, s, 2),  # sill, as deep as the box
             _part(-X, X, -0.4 * Y, Y, Z - f, Z, 0), _part(-X, X, -0.4 * Y, Y, s, s + f, 0),
             _part(-X, -X + f, -0.4 * Y, Y, s, Z, 0), _part(X - f, X, -0.4 * Y, Y, s, Z, 0),
             _part(-X + f, X - f, Y - 0.02, Y, s + f, Z - f, 1)]
    nx, nz = int(rng.integers(1, 4)), int(rng.integers(1, 3))
    for i in range(1, nx + 1):
        x = -X + 2 * X * i / (nx + 1)
        parts.append(_part(x - 0.015, x + 0.015, -0.2 * Y, Y - 0.02, s + f, Z - f, 0))
    for j in range(1, nz + 1):
        z = s + (Z - s) * j / (nz + 1)
        parts.append(_part(-X + f, X - f, -0.2 * Y, Y - 0.02, z - 0.015, z + 0.015, 0))
    return parts


def _t_picture_mat(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    f, m = rng.uniform(0.02, 0.05), rng.uniform(0.03, 0.08)
    return [_part(-X, X, -Y, Y, 0, f, 0), _part(-X, X, -Y, Y, Z - f, Z, 0),
            _part(-X, -X + f, -Y, Y, 0, Z, 0), _part(X - f, X, -Y, Y, 0, Z, 0),
            _part(-X + f, X - f, -0.3 * Y, Y, f, Z - f, 3),
            _part(-X + f + m, X - f - m, -0.4 * Y, Y, f + m, Z - f - m, 1)]


def _t_curtain_split(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, Y - 0.03, Y, Z - 0.04, Z, 1)]
    for side in (-1, 1):
        w = 2 * X * rng.uniform(0.22, 0.4)
        n = int(rng.integers(3, 6))
        for i in range(n):  # a gathered bunch of folds at each end
            xa = side * X - side * i * w / n
            xb = side * X - side * (i + 1) * w / n
            y0 = -Y if i % 2 == 0 else -0.3 * Y
            parts.append(_part(min(xa, xb), max(xa, xb), y0, Y - 0.03, 0, Z - 0.04, 0))
    return parts


def _t_desk_legs(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = 0.03
    return ([_part(-X, X, -Y, Y, Z - top, Z, 0),
             _part(-X + 0.05, X - 0.05, Y - 0.03, Y - 0.01, 0.35 * Z, Z - top, 1)]
            + _legs(X, Y, 0, Z - top, 0.045))


# ---- out-of-distribution templates (used by --style ood only) ---------------------------------

def _t_table_trestle(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = 0.05
    parts = [_part(-X, X, -Y, Y, Z - top, Z, 0),
             _part(-0.75 * X, 0.75 * X, -0.04, 0.04, 0.35 * Z, 0.42 * Z, 1)]
    for sx in (-1, 1):
        x = sx * 0.78 * X
        parts += [_part(x - 0.03, x + 0.03, -0.6 * Y, 0.6 * Y, 0.06, Z - top, 1),
                  _part(x - 0.04, x + 0.04, -0.95 * Y, 0.95 * Y, 0, 0.06, 1)]
    return parts


def _t_chair_office(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    seat_z = min(rng.uniform(0.45, 0.52), 0.6 * Z)
    return [_part(-0.9 * X, 0.9 * X, -Y, 0.8 * Y, seat_z - 0.07, seat_z, 0),
            _part(-0.85 * X, 0.85 * X, 0.8 * Y, Y, seat_z + 0.1, Z, 0),
            _part(-0.04, 0.04, 0.75 * Y, 0.85 * Y, seat_z - 0.07, seat_z + 0.12, 1),
            _part(-0.03, 0.03, -0.03, 0.03, 0.05, seat_z - 0.07, 1),
            _part(-X, X, -0.03, 0.03, 0, 0.05, 1), _part(-0.03, 0.03, -Y, Y, 0, 0.05, 1)]


def _t_stool_block(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-0.8 * X, 0.8 * X, -0.8 * Y, 0.8 * Y, 0, Z - 0.08, 1),
            _part(-X, X, -Y, Y, Z - 0.08, Z, 0)]


def _t_desk_trestle(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top = 0.025
    parts = [_part(-X, X, -Y, Y, Z - top, Z, 0)]
    for sx in (-1, 1):
        x = sx * (X - 0.06)
        parts += [_part(x - 0.025, x + 0.025, -Y + 0.04, -Y + 0.08, 0.04, Z - top, 1),
                  _part(x - 0.025, x + 0.025, Y - 0.08, Y - 0.04, 0.04, Z - top, 1),
                  _part(x - 0.03, x + 0.03, -Y, Y, 0, 0.04, 1),
                  _part(x - 0.025, x + 0.025, -Y + 0.04, Y - 0.04, Z - top - 0.06, Z - top, 1)]
    parts.append(_part(-X, X, Y - 0.04, Y, Z - top - 0.04, Z - top, 1))  # span x to the ends
    return parts


def _t_sofa_legs(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    leg, arm = 0.12, 0.08
    seat = 0.45 * Z / 0.85
    parts = [_part(-X, X, -Y, Y, leg, leg + 0.12, 1),
             _part(-X + arm, X - arm, -Y, Y - 0.18, leg + 0.12, seat, 0),
             _part(-X, -X + arm, -Y, Y, leg + 0.12, 0.65 * Z, 1),
             _part(X - arm, X, -Y, Y, leg + 0.12, 0.65 * Z, 1)]
    n = int(rng.integers(2, 4))
    w = (2 * X - 2 * arm) / n
    for i in range(n):
        x0 = -X + arm + i * w
        parts.append(_part(x0 + 0.01, x0 + w - 0.01, Y - 0.18, Y, leg + 0.12, Z, 2))
    parts += _legs(0.95 * X, 0.95 * Y, 0, leg, 0.03, mat=3)
    return parts


def _t_bed_platform(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    plat = 0.22 * Z
    parts = [_part(-X, X, -Y, Y - 0.08, 0, plat, 1),
             _part(-X + 0.1, X - 0.1, -Y + 0.1, Y - 0.12, plat, 0.5 * Z, 0),
             _part(-X, X, Y - 0.08, Y, 0, Z, 3)]
    n = 1 if X < 0.6 else 2
    w = (2 * X - 0.3) / n
    for i in range(n):
        x0 = -X + 0.15 + i * w
        parts.append(_part(x0 + 0.03, x0 + w - 0.03, Y - 0.5, Y - 0.14, 0.5 * Z, 0.58 * Z, 2))
    return parts


def _t_cabinet_plinth(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    top, plinth = 0.03, 0.09
    parts = [_part(-X, X, -Y, Y, Z - top, Z, 3),
             _part(-X + 0.01, X - 0.01, -Y + 0.06, Y, 0, plinth, 1),
             _part(-X + 0.01, X - 0.01, -Y + 0.03, Y, plinth, Z - top, 0)]
    n = 1 if X < 0.35 else 2
    w = (2 * X - 0.02) / n
    for i in range(n):
        x0 = -X + 0.01 + i * w
        parts.append(_part(x0 + 0.004, x0 + w - 0.004, -Y + 0.01, -Y + 0.03, plinth + 0.005,
                           Z - top - 0.005, 0))
        hx = x0 + (w - 0.05 if i % 2 == 0 else 0.05)
        parts.append(_part(hx - 0.008, hx + 0.008, -Y + 0.002, -Y + 0.01, plinth + 0.1,
                           Z - top - 0.1, 2))
    return parts


def _t_stove_glass(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.02, Y, 0, Z - 0.01, 0), _part(-X, X, -Y + 0.02, Y, Z - 0.01, Z, 2),
            _part(-0.8 * X, 0.8 * X, -Y, -Y + 0.02, 0.1 * Z, 0.7 * Z, 2),
            _part(-0.8 * X, 0.8 * X, -Y, -Y + 0.02, 0.8 * Z, 0.86 * Z, 1)]


def _t_oven_tall(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y + 0.025, Y, 0, Z, 0)]
    for z0, z1 in ((0.08 * Z, 0.48 * Z), (0.52 * Z, 0.92 * Z)):
        parts += [_part(-0.9 * X, 0.9 * X, -Y + 0.01, -Y + 0.025, z0, z1, 2),
                  _part(-0.7 * X, 0.7 * X, -Y, -Y + 0.01, z1 - 0.06, z1 - 0.04, 1)]
    return parts


def _t_counter_open(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y, Y, Z - 0.035, Z, 2),
            _part(-X, -X + 0.04, -Y + 0.03, Y, 0, Z - 0.035, 0),
            _part(X - 0.04, X, -Y + 0.03, Y, 0, Z - 0.035, 0),
            _part(-X + 0.04, X - 0.04, Y - 0.02, Y, 0, Z - 0.035, 1),
            _part(-X + 0.04, X - 0.04, -Y + 0.05, Y - 0.02, 0.12, 0.15, 0),
            _part(-X + 0.04, X - 0.04, -Y + 0.05, Y - 0.02, 0.5 * Z, 0.5 * Z + 0.03, 0)]


def _t_shelf_ladder(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    p = 0.035
    parts = [_part(sx * X - (p if sx > 0 else 0), sx * X + (0 if sx > 0 else p),
                   sy * Y - (p if sy > 0 else 0), sy * Y + (0 if sy > 0 else p), 0, Z, 1)
             for sx in (-1, 1) for sy in (-1, 1)]
    n = int(rng.integers(3, 6))
    for i in range(n):
        z = 0.1 + i * (Z - 0.12) / (n - 1)
        parts.append(_part(-X + p, X - p, -Y + 0.005, Y - 0.005, z - 0.02, z, 0))
        if i < n - 1 and rng.random() < 0.7:  # a box or two on the board
            bx = float(rng.uniform(-X + 0.1, X - 0.3))
            bh = min(0.25, (Z - 0.12) / (n - 1) - 0.05)
            parts.append(_part(bx, bx + 0.2, -Y + 0.05, Y - 0.05, z, z + bh, 2 + i % 3))
    return parts


def _t_door_glass(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    a = rng.uniform(0.04, 0.07)
    parts = [_part(-X, -X + a, -Y, Y, 0, Z, 1), _part(X - a, X, -Y, Y, 0, Z, 1),
             _part(-X, X, -Y, Y, Z - a, Z, 1),
             _part(-X + a, X - a, -Y + 0.03, Y, 0, Z - a, 0),
             _part(-X + a + 0.1, X - a - 0.1, -Y + 0.025, -Y + 0.03, 0.35 * Z, Z - a - 0.12, 2)]
    kx = X - a - 0.07 if rng.random() < 0.5 else -X + a + 0.07
    parts.append(_part(kx - 0.012, kx + 0.012, -Y, -Y + 0.025, 0.6, 1.4, 2))
    return parts


def _t_window_tall(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    f = rng.uniform(0.07, 0.1)
    tz = 0.72 * Z
    return [_part(-X, X, -Y, Y, 0, 0.05, 3),
            _part(-X, X, -0.5 * Y, Y, Z - f, Z, 0), _part(-X, -X + f, -0.5 * Y, Y, 0.05, Z, 0),
            _part(X - f, X, -0.5 * Y, Y, 0.05, Z, 0),
            _part(-X + f, X - f, -0.3 * Y, Y, tz - 0.03, tz + 0.03, 0),
            _part(-X + f, X - f, Y - 0.02, Y, 0.05, Z - f, 1)]


def _t_picture_canvas(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.002, Y, 0, Z, 1),
            _part(-0.7 * X, 0.7 * X, -Y, -Y + 0.002, 0.2 * Z, 0.8 * Z, 2)]


def _t_tv_speaker(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.01, Y - 0.03, 0.18 * Z, Z, 0),
            _part(-X + 0.05, X - 0.05, -Y, -Y + 0.01, 0.22 * Z, Z - 0.04, 1),
            _part(-X, X, -Y + 0.02, Y - 0.03, 0, 0.15 * Z, 3),
            _part(-0.25 * X, 0.25 * X, Y - 0.03, Y, 0.3 * Z, 0.8 * Z, 0)]


def _t_curtain_roman(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    parts = [_part(-X, X, -Y, Y, Z - 0.06, Z, 1), _part(-X + 0.02, X - 0.02, 0.3 * Y, Y, 0, Z - 0.06, 0)]
    n = int(rng.integers(4, 8))
    for i in range(n):  # horizontal folds proud of the panel
        z = (i + 0.5) * (Z - 0.06) / n
        parts.append(_part(-X + 0.02, X - 0.02, -0.6 * Y, 0.3 * Y, z - 0.03, z + 0.03, 0))
    return parts


def _t_toilet_wall(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, Y - 0.14, Y, 0, Z, 1),
            _part(-0.8 * X, 0.8 * X, -Y, Y - 0.14, 0.2, 0.4, 0),
            _part(-0.85 * X, 0.85 * X, -Y + 0.02, Y - 0.16, 0.4, 0.42, 2)]


def _t_sink_vanity(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.03, Y, 0, Z - 0.12, 1),
            _part(-X + 0.01, -0.005, -Y, -Y + 0.03, 0.05, Z - 0.15, 3),
            _part(0.005, X - 0.01, -Y, -Y + 0.03, 0.05, Z - 0.15, 3),
            _part(-X, X, -Y, Y, Z - 0.12, Z - 0.1, 0),
            _part(-0.8 * X, 0.8 * X, -Y + 0.03, Y - 0.1, Z - 0.1, Z - 0.04, 0),
            _part(-0.02, 0.02, Y - 0.1, Y - 0.05, Z - 0.1, Z, 2)]


def _t_bathtub_feet(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t, f = 0.05, 0.12
    return [_part(-X + 0.05, X - 0.05, -Y + 0.1, Y - 0.1, f, f + 0.06, 0),
            _part(-X, -X + t, -Y + 0.05, Y - 0.05, f, Z, 0), _part(X - t, X, -Y + 0.05, Y - 0.05, f, Z, 0),
            _part(-X + t, X - t, -Y, -Y + t, f, Z, 0), _part(-X + t, X - t, Y - t, Y, f, Z, 0)] + \
        _legs(0.8 * X, 0.8 * Y, 0, f, 0.06, mat=2)


def _t_bin_open(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    t = 0.012
    return [_part(-X, X, -Y, Y, 0, 0.02, 0), _part(-X, -X + t, -Y, Y, 0, Z, 0),
            _part(X - t, X, -Y, Y, 0, Z, 0), _part(-X + t, X - t, -Y, -Y + t, 0, Z, 0),
            _part(-X + t, X - t, Y - t, Y, 0, Z, 0)]


def _t_fireplace_slab(d, rng):
    X, Y, Z = d[0] / 2, d[1] / 2, d[2]
    return [_part(-X, X, -Y + 0.08, Y, 0, Z - 0.05, 0),
            _part(-0.45 * X, 0.45 * X, -Y + 0.07, -Y + 0.08, 0.15 * Z, 0.6 * Z, 2),
            _part(-X, X, -Y, Y, Z - 0.05, Z, 3),
            _part(-X, X, -Y, -Y + 0.08, 0, 0.06, 1)]


VARIANTS = {
    'table': ((_t_table_pedestal,), (_t_table_trestle,)),
    'stool': ((), (_t_stool_block,)),
    'desk': ((_t_desk_legs,), (_t_desk_trestle,)),
    'chair': ((_t_chair_panel,), (_t_chair_office,)),
    'sofa': ((), (_t_sofa_legs,)),
    'bed': ((), (_t_bed_platform,)),
    'cabinet': ((_t_cabinet_drawers,), (_t_cabinet_plinth,)),
    'stove': ((), (_t_stove_glass,)),
    'oven': ((), (_t_oven_tall,)),
    'counter': ((), (_t_counter_open,)),
    'shelf': ((_t_shelf_cubby,), (_t_shelf_ladder,)),
    'door': ((_t_door_panels,), (_t_door_glass,)),
    'window': ((_t_window_grid,), (_t_window_tall,)),
    'picture': ((_t_picture_mat,), (_t_picture_canvas,)),
    'tv': ((), (_t_tv_speaker,)),
    'curtain': ((_t_curtain_split,), (_t_curtain_roman,)),
    'toilet': ((), (_t_toilet_wall,)),
    'sink': ((), (_t_sink_vanity,)),
    'bathtub': ((), (_t_bathtub_feet,)),
    'bin': ((), (_t_bin_open,)),
    'fireplace': ((), (_t_fireplace_slab,)),
}
assert set(VARIANTS) == set(TEMPLATES)


def template_choices(template: str, family: str):
    """The template functions a style family draws from for one v1 template name."""
    ind, ood = VARIANTS[template]
    return (TEMPLATES[template],) + ind if family == 'id' else ood
