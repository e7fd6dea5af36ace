"""Whether a plate rests on its supports: plain geometry shared by the configuration checks,
the navigator's smallest formation scale and the simulator's contact model.

No I/O and no state; every function takes arrays in the world (or plate) frame, lengths in metres.
"""

from __future__ import annotations

import numpy as np

from contract.geometry import convex_hull, depth_in_convex, distance_to_convex


def supports_hold(points_m: np.ndarray, com_m: np.ndarray, tol_m: float = 1e-3) -> tuple[bool, str]:
    """Whether points (m, 2) can carry a body with centre of mass ``com_m`` (2,).

    They must include three non-aligned points (some point farther than ``tol_m`` from the
    line through the others, measured by the second singular value of the centred points) and
    the COM must lie inside their convex hull. Returns (ok, reason); reason is "" when ok.
    """
    p = np.asarray(points_m, dtype=float)
    if len(p) < 3:
        return False, f"only {len(p)} supports"
    if aligned(p, tol_m):
        return False, "supports aligned"
    hull = convex_hull(p)
    if len(hull) < 3 or depth_in_convex(np.asarray(com_m, dtype=float)[None, :], hull)[0] < -1e-12:
        return False, "centre of mass outside the support polygon"
    return True, ""


def aligned(points_m: np.ndarray, tol_m: float = 1e-3) -> bool:
    """Whether points (m, 2) lie on one line within ``tol_m``: the smaller singular value of the
    centred points, sqrt of the smaller eigenvalue of the 2x2 scatter matrix, below ``tol_m``."""
    c = points_m - points_m.mean(axis=0)
    sxx, syy, sxy = float(c[:, 0] @ c[:, 0]), float(c[:, 1] @ c[:, 1]), float(c[:, 0] @ c[:, 1])
    half_tr = 0.5 * (sxx + syy)
    small = half_tr - np.sqrt(max(half_tr**2 - (sxx * syy - sxy**2), 0.0))
    return small < tol_m**2


def _offsets(offsets_m: np.ndarray) -> np.ndarray:
    r = np.asarray(offsets_m, dtype=float)
    if r.ndim != 2 or r.shape[1] != 2 or len(r) < 1:
        raise ValueError(f"offsets_m: expected shape (N, 2), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("offsets_m: contains non-finite values")
    return r


def minimum_supported_scale(
    offsets_m: np.ndarray,
    plate_half_extents_m: np.ndarray,
    *,
    contact_radius_m: float = 0.0,
    edge_margin_m: float = 0.0,
    support_margin_m: float = 0.0,
    max_overhang_m: float | None = None,
) -> float:
    """Smallest scale s in (0, 1] at which the plate stays supported.

    The plate (centre at the formation's centre of mass, half-extents (a, b)) rests on contacts
    at s r_i^Δ, each a disc of ``contact_radius_m``. Conditions, for all s in [s_min, 1]:

    (a) contacts inside the footprint with a margin: |s r_ix| + rho <= a - m, |s r_iy| + rho <= b - m
        (tightest at s = 1; a ValueError if the nominal formation already violates it);
    (b) the plate's centre inside the contacts' hull by ``support_margin_m``: the hull scales
        with s, so s * depth0 >= margin, s >= margin / depth0;
    (c) optionally, no footprint corner farther than ``max_overhang_m`` from the contacts' hull
        (the distance falls monotonically with s: solved by bisection).

    Parameters
    ----------
    offsets_m : (N, 2)
    plate_half_extents_m : (2,)

    Returns
    -------
    float : the smallest admissible scale.
    """
    r = _offsets(offsets_m)
    half = np.asarray(plate_half_extents_m, dtype=float)
    if half.shape != (2,) or not np.all(half > 0.0):
        raise ValueError(f"plate_half_extents_m: expected 2 positive values, got {half}")
    # (a) at s = 1
    reach = np.max(np.abs(r), axis=0) + contact_radius_m
    if np.any(reach > half - edge_margin_m + 1e-12):
        raise ValueError(
            f"offsets_m: contacts reach {reach} beyond the plate's half-extents {half} "
            f"less the margin {edge_margin_m} m"
        )
    s_min = 1e-6
    hull = convex_hull(r)
    if support_margin_m > 0.0:
        depth0 = float(depth_in_convex(np.zeros((1, 2)), hull)[0]) if len(hull) >= 3 else 0.0
        if depth0 <= 0.0:
            raise ValueError("offsets_m: the plate's centre is not inside the contacts' hull")
        s_min = max(s_min, support_margin_m / depth0)
    if max_overhang_m is not None:
        corners = half * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)

        def overhang(s: float) -> float:
            return float(np.max(distance_to_convex(corners, s * hull)))

        if overhang(1.0) > max_overhang_m:
            raise ValueError(f"max_overhang_m: the nominal formation overhangs {overhang(1.0):.3f} m")
        lo, hi = s_min, 1.0
        if overhang(lo) > max_overhang_m:
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if overhang(mid) <= max_overhang_m else (mid, hi)
            s_min = hi
    return float(min(s_min, 1.0))
