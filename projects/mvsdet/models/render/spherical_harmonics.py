"""Real spherical harmonics of any degree (the colour model of the Gaussians)."""
import math

import torch


def num_sh_coeffs(degree: int) -> int:
    return (degree + 1) ** 2


def sh_basis(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """Orthonormal real spherical harmonics at unit directions.

    dirs (..., 3) unit vectors -> (..., (degree + 1)^2), ordered l = 0..degree, m = -l..l.
    Built from the associated Legendre recurrences on P_l^m / sin^m(theta) and the real and
    imaginary parts of (x + i y)^m (which carry sin^m(theta) cos / sin(m phi)), so no angle is
    computed and the poles are regular. Y_0^0 = 1 / (2 sqrt(pi)) as in 3DGS.
    """
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    out = [None] * num_sh_coeffs(degree)
    # (x + i y)^m, m = 0..degree
    re, im = [torch.ones_like(x)], [torch.zeros_like(x)]
    for _ in range(degree):
        re.append(re[-1] * x - im[-1] * y)
        im.append(re[-2] * y + im[-1] * x)
    for m in range(degree + 1):
        # Q_l^m = P_l^m / sin^m: Q_m^m = (-1)^m (2m-1)!!, then the three-term recurrence in l
        q_prev = None
        q = torch.full_like(z, (-1.0) ** m * _double_factorial(2 * m - 1))
        for l in range(m, degree + 1):
            if l == m + 1:
                q_prev, q = q, z * (2 * m + 1) * q
            elif l > m + 1:
                q_prev, q = q, ((2 * l - 1) * z * q - (l + m - 1) * q_prev) / (l - m)
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) /
                          math.factorial(l + m))
            if m == 0:
                out[l * l + l] = k * q
            else:
                out[l * l + l + m] = math.sqrt(2) * k * re[m] * q
                out[l * l + l - m] = math.sqrt(2) * k * im[m] * q
    return torch.stack(out, -1)


def _double_factorial(n: int) -> float:
    r = 1.0
    while n > 1:
        r *= n
        n -= 2
    return r


def sh_to_rgb(coeffs: torch.Tensor, dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """coeffs (G, (degree + 1)^2, 3), dirs (G, 3) unit -> colours (G, 3), 3DGS convention
    (offset 0.5, clamped at 0)."""
    basis = sh_basis(dirs, degree)  # (G, K)
    return ((basis[..., None] * coeffs).sum(-2) + 0.5).clamp(min=0)


SH_C0 = 0.5 / math.sqrt(math.pi)
