"""
A robot's params with its inertial parameters off, as a CAD model or a datasheet is.

Used to test and benchmark identification and detection against a model that is wrong in a
known, seeded way.
"""

from typing import Any, Dict, Mapping

import numpy as np

from ..model.validation import inertia_tensor


def _triangle(tensor: np.ndarray) -> bool:
    a, b, c = np.linalg.eigvalsh(tensor)
    return a > 0.0 and a + b > c


def perturbed_params(params: Mapping[str, Any], level: float, seed: int,
                     base: bool = True) -> Dict[str, Any]:
    """
    Return ``params`` with every link's mass, centre of mass and inertia off by up to ±level.

    Each link's mass and each component of its centre of mass are scaled by (1 + u), u
    uniform in [-level, level]; its inertia becomes D I D with D = diag(sqrt(1 + u_i))
    (positive definite stays so; draws breaking the triangle inequality are redrawn). With
    ``base``, the base part's mass and centre of mass are scaled the same way.

    Parameters
    ----------
    params : mapping
        Flat parameters (``links.mass``...), validated.
    level : float
        Largest relative error, e.g. 0.2.
    seed : int
        Seed of the draws.
    base : bool
        Perturb ``base.*`` too.

    """
    rng = np.random.default_rng([seed, 104729])
    out = dict(params)
    masses = np.asarray(params['links.mass'], dtype=float)
    n = masses.size
    out['links.mass'] = (masses * (1.0 + rng.uniform(-level, level, n))).tolist()
    coms = np.asarray(params['links.com'], dtype=float)
    out['links.com'] = (coms * (1.0 + rng.uniform(-level, level, coms.size))).tolist()
    inertias = np.asarray(params['links.inertia'], dtype=float).reshape(n, 6)
    values = []
    for i in range(n):
        tensor = inertia_tensor('links.inertia', inertias[i])
        for _ in range(100):
            d = np.diag(np.sqrt(1.0 + rng.uniform(-level, level, 3)))
            candidate = d @ tensor @ d
            if _triangle(candidate):
                break
        else:
            candidate = tensor * (1.0 + rng.uniform(-level, level))
        values.extend([candidate[0, 0], candidate[0, 1], candidate[0, 2], candidate[1, 1],
                       candidate[1, 2], candidate[2, 2]])
    out['links.inertia'] = [float(v) for v in values]
    if base:
        out['base.mass'] = float(params.get('base.mass') or 0.0) * (
            1.0 + rng.uniform(-level, level))
        com = np.asarray(params.get('base.com') or [0.0] * 3, dtype=float)
        out['base.com'] = (com * (1.0 + rng.uniform(-level, level, 3))).tolist()
    return out
