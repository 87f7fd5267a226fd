"""From Blender's Principled BSDF (metallic workflow) to the shader's Blinn-Phong inputs.

The one definition of the mapping Convert Materials applies; written once against a small set
of operations (``Ops``) so that numpy (``NUMPY``, float64 references and tests) and the node
builder (``blender/convert.py``, which folds constants and makes Math nodes for linked
inputs) evaluate the same formulas:

* diffuse colour ``kd = base (1 - metallic)`` (Principled: metals have no diffuse);
* specular colour ``ks = F0 (n + 8) / 8``, with ``F0 = mix(F0_dielectric, base, metallic)``
  and ``F0_dielectric = tint · ((ior - 1) / (ior + 1))² · 2 · level`` (Principled's Specular
  IOR Level scales the dielectric F0, 0.5 leaving it as the IOR gives; Specular Tint colours
  it); ``(n + 8) / 8`` is the normalization of Blinn-Phong (the lobe ``(n + 8)/(8π) cos^n``
  holds its energy as the exponent grows; the shader's ``E/π`` carries the ``1/π``);
* exponent ``n = 2 / α² - 2`` with ``α = roughness²`` (Walter et al.'s Blinn-Phong
  equivalent of a Beckmann/GGX lobe of width α), clamped to the shader's 1 to 10 000.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import contract

#: The exponent's range (the shader's limits).
N_MIN, N_MAX = contract.LIMITS["exponent"]
#: alpha^2 below this gives n above N_MAX anyway (2 / 1e-6 - 2 > 10 000): no division by 0.
_A2_MIN = 1e-6


@dataclass(frozen=True)
class Ops:
    """Scalar and colour arithmetic: numbers, arrays or node sockets, by who evaluates."""

    add: Callable[[Any, Any], Any]
    sub: Callable[[Any, Any], Any]
    mul: Callable[[Any, Any], Any]
    div: Callable[[Any, Any], Any]
    max: Callable[[Any, Any], Any]
    min: Callable[[Any, Any], Any]
    cadd: Callable[[Any, Any], Any]  # colour + colour
    csub: Callable[[Any, Any], Any]
    cmul: Callable[[Any, Any], Any]  # colour * colour, per channel
    cscale: Callable[[Any, Any], Any]  # colour * scalar


def _scale(c, s):
    return np.asarray(c, np.float64) * np.asarray(s, np.float64)[..., None]


NUMPY = Ops(np.add, np.subtract, np.multiply, np.divide, np.maximum, np.minimum,
            np.add, np.subtract, np.multiply, _scale)


def exponent(roughness, ops: Ops = NUMPY):
    """Blinn-Phong exponent of a Principled roughness: ``2 / α² - 2``, ``α = roughness²``."""
    r2 = ops.mul(roughness, roughness)
    a2 = ops.max(ops.mul(r2, r2), _A2_MIN)
    return ops.min(ops.max(ops.sub(ops.div(2.0, a2), 2.0), float(N_MIN)), float(N_MAX))


def diffuse_colour(base, metallic, ops: Ops = NUMPY):
    """``base (1 - metallic)``."""
    return ops.cscale(base, ops.sub(1.0, metallic))


def dielectric_f0(ior, level, tint, ops: Ops = NUMPY):
    """``tint ((ior - 1)/(ior + 1))² 2 level``: Principled's dielectric reflectance at normal
    incidence."""
    r = ops.div(ops.sub(ior, 1.0), ops.add(ior, 1.0))
    return ops.cscale(tint, ops.mul(ops.mul(r, r), ops.mul(2.0, level)))


def specular_colour(base, metallic, ior, level, tint, n, ops: Ops = NUMPY):
    """``mix(F0_dielectric, base, metallic) (n + 8) / 8``."""
    f0d = dielectric_f0(ior, level, tint, ops)
    f0 = ops.cadd(f0d, ops.cscale(ops.csub(base, f0d), metallic))
    return ops.cscale(f0, ops.div(ops.add(n, 8.0), 8.0))


#: The mapping as the README and each converted material's record state it.
MAPPING = {
    "diffuse": "base colour x (1 - metallic)",
    "specular": "mix(F0 dielectric, base colour, metallic) x (n + 8) / 8 (normalized Blinn-Phong), "
                "F0 dielectric = specular tint x ((IOR - 1) / (IOR + 1))^2 x 2 x specular IOR level",
    "exponent": f"n = 2 / alpha^2 - 2, alpha = roughness^2, clamped to [{N_MIN:g}, {N_MAX:g}]",
    "emission": "emission colour x emission strength, added",
    "alpha": "kept: a Mix Shader with Transparent BSDF by the alpha",
    "normal": "the Normal Map node's image and strength, baked into the offset map",
}
