"""The silhouette of a ball in a capture: a circle fitted to the edge of its mask.

Edge points: between every mask pixel and a 4-neighbour outside the mask, the midpoint of the
two pixel centres (x right, y down, pixel (i, j) centred at (j + 0.5, i + 0.5)); edges along the
image border are not silhouette and are left out, so a ball cut by the border still fits its
arc. The circle minimises the geometric distances |p - c| - r (Levenberg-Marquardt from the
algebraic Kasa fit). On rasterised discs the edge points scatter by +-0.5 px about the circle
(RMS about 0.23 px), and the centre and radius come out within about 0.01 px (R = 90 px;
measured on 30 random sub-pixel centres; the mask's centroid and area do no better).

When the mask is exactly a digitised disc (every pixel centre inside some circle is in the
mask, every other one out), the circles that digitise to it form a small convex set: with
k = |c|^2 - r^2, a point p is inside iff |p|^2 - 2 p . c + k < 0, linear in (c, k). The circle
taken is then the one farthest from every border pixel centre (a linear programme over the
border pixels, the margin in pixels ~ (|p - c|^2 - r^2) / 2r): 4-6x closer to the truth than
least squares (mean errors 0.0026, 0.0022, 0.0016 px in cx, cy, r at R = 88 px over 20 random
centres). A mask that is not a digitised disc (hand-drawn, or with a single stray pixel) has no
such circle (negative margin) and keeps the least-squares one; ``method`` says which was used.

Only the mask's largest connected region, its holes filled, is fitted (a few stray pixels are
counted, not fitted). Bad masks are refused with one line: a mask whose edge does not follow a circle (RMS distance
over ``MAX_RMS_PX``), whose area is not the circle's (``MAX_AREA_MISMATCH``), or whose circle
leaves the image (the sphere model needs the whole silhouette).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .._base.errors import BumpfitError

MAX_RMS_PX = 1.0            # a hand-drawn mask of a ball stays well under this
MAX_AREA_MISMATCH = 0.05    # |pixels - pi r^2| / (pi r^2)
MIN_RADIUS_PX = 4.0
LEAVE_TOLERANCE_PX = 1.0    # how far the circle may pass the image border (a rasterised edge)


@dataclass(frozen=True)
class Circle:
    cx: float                 # centre, pixels from the left edge
    cy: float                 # centre, pixels from the top edge
    r: float                  # radius, pixels
    rms_px: float = 0.0       # RMS of the edge points' distances to the circle
    max_px: float = 0.0       # largest of those distances
    edge_points: int = 0
    stray_px: int = 0         # mask pixels outside its largest connected region (left out of the fit)
    method: str = "given"     # least-squares | digital-disc (see the module docstring) | given

    def describe(self) -> dict:
        return {f"circle_{k}": v for k, v in asdict(self).items()}


def edge_points(mask: np.ndarray) -> np.ndarray:
    """(N, 2) x, y of the midpoints between mask pixels and their 4-neighbours outside it."""
    mask = np.asarray(mask, bool)
    pts = []
    i, j = np.nonzero(mask[:, 1:] != mask[:, :-1])
    pts.append(np.stack([j + 1.0, i + 0.5], -1))
    i, j = np.nonzero(mask[1:, :] != mask[:-1, :])
    pts.append(np.stack([j + 0.5, i + 1.0], -1))
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def _kasa(p):
    """Algebraic circle: x^2 + y^2 + D x + E y + F = 0 in least squares."""
    A = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    D, E, F = np.linalg.lstsq(A, -(p ** 2).sum(1), rcond=None)[0]
    c = np.array([-D / 2, -E / 2])
    return c, float(np.sqrt(max(c @ c - F, 1e-12)))


def circle_through(points: np.ndarray) -> Circle:
    """The geometric least-squares circle through edge points."""
    from scipy.optimize import least_squares
    c, r = _kasa(points)

    def distances(q):
        return np.hypot(points[:, 0] - q[0], points[:, 1] - q[1]) - q[2]
    sol = least_squares(distances, [c[0], c[1], r], method="lm")
    d = distances(sol.x)
    return Circle(cx=float(sol.x[0]), cy=float(sol.x[1]), r=float(abs(sol.x[2])), rms_px=float(np.sqrt(np.mean(d ** 2))),
                  max_px=float(np.abs(d).max()), edge_points=len(points), method="least-squares")


def _border_centres(mask):
    """Centres of mask pixels with a 4-neighbour outside it, and of outside pixels with one
    inside (neighbours within the image only)."""
    inside_nb = np.zeros_like(mask)
    outside_nb = np.zeros_like(mask)
    for a, b in (((slice(1, None),), (slice(None, -1),)), ((slice(None), slice(1, None)), (slice(None), slice(None, -1)))):
        inside_nb[a] |= mask[b]
        inside_nb[b] |= mask[a]
        outside_nb[a] |= ~mask[b]
        outside_nb[b] |= ~mask[a]
    centres = []
    for sel in (mask & outside_nb, ~mask & inside_nb):
        i, j = np.nonzero(sel)
        centres.append(np.stack([j + 0.5, i + 0.5], -1))
    return centres


def digital_disc(mask, guess: Circle):
    """The circle farthest from the border pixel centres among those that digitise to ``mask``
    (pixel centre strictly inside <=> in the mask), or None when no circle does."""
    from scipy.optimize import linprog
    p_in, p_out = _border_centres(np.asarray(mask, bool))
    if not len(p_in) or not len(p_out):
        return None
    two_r = 2 * guess.r
    # unknowns (cx, cy, k, t): inside  |p|^2 - 2 p.c + k + 2 r t <= 0; outside -(...) + 2 r t <= 0
    A = np.vstack([np.column_stack([-2 * p_in, np.ones(len(p_in)), np.full(len(p_in), two_r)]),
                   np.column_stack([2 * p_out, -np.ones(len(p_out)), np.full(len(p_out), two_r)])])
    b = np.concatenate([-(p_in ** 2).sum(1), (p_out ** 2).sum(1)])
    sol = linprog([0, 0, 0, -1], A_ub=A, b_ub=b, bounds=[(None, None)] * 3 + [(None, 1.0)], method="highs")
    if sol.status != 0 or not sol.x[3] > 0:
        return None
    cx, cy, k, _ = sol.x
    r2 = cx * cx + cy * cy - k
    if not r2 > 0:
        return None
    return Circle(cx=float(cx), cy=float(cy), r=float(np.sqrt(r2)), rms_px=guess.rms_px, max_px=guess.max_px,
                  edge_points=guess.edge_points, method="digital-disc")


def fit_circle(mask: np.ndarray, what: str = "mask.png") -> Circle:
    """The ball's circle from its mask, or a one-line BumpfitError saying why the mask is not one."""
    from dataclasses import replace
    from scipy import ndimage
    mask = np.asarray(mask, bool)
    H, W = mask.shape
    if not mask.any():
        raise BumpfitError(f"{what} selects no pixel")
    labels, count = ndimage.label(mask)
    sizes = np.bincount(labels.ravel())[1:]
    region = labels == 1 + int(np.argmax(sizes))
    stray = int(mask.sum() - region.sum())
    if stray > MAX_AREA_MISMATCH * region.sum():
        raise BumpfitError(f"{what} is not a disc: {count} separate regions ({stray} pixels outside the largest)")
    mask = ndimage.binary_fill_holes(region)
    area = int(mask.sum())
    pts = edge_points(mask)
    if len(pts) < 8:
        raise BumpfitError(f"{what} is not a disc: its edge has {len(pts)} points (the ball needs a radius of at "
                           f"least {MIN_RADIUS_PX:g} px)")
    circle = circle_through(pts)
    if circle.rms_px > MAX_RMS_PX:
        raise BumpfitError(f"{what} is not a disc: its edge is {circle.rms_px:.2f} px RMS (max {circle.max_px:.1f}) from "
                           f"the best circle (at most {MAX_RMS_PX:g} px allowed)")
    if circle.r < MIN_RADIUS_PX:
        raise BumpfitError(f"{what} is not a disc of a usable size: radius {circle.r:.1f} px "
                           f"(at least {MIN_RADIUS_PX:g} px needed)")
    t = LEAVE_TOLERANCE_PX
    if circle.cx - circle.r < -t or circle.cy - circle.r < -t or circle.cx + circle.r > W + t \
            or circle.cy + circle.r > H + t:
        raise BumpfitError(f"the sphere leaves the image: circle centre ({circle.cx:.1f}, {circle.cy:.1f}) px, "
                           f"radius {circle.r:.1f} px in a {W} x {H} image (the sphere model needs its whole silhouette)")
    mismatch = abs(area - np.pi * circle.r ** 2) / (np.pi * circle.r ** 2)
    if mismatch > MAX_AREA_MISMATCH:
        raise BumpfitError(f"{what} is not a disc: it holds {area} pixels where its circle (radius {circle.r:.1f} px) "
                           f"holds {np.pi * circle.r ** 2:.0f} ({100 * mismatch:.0f}% off; holes or extra regions?)")
    touches_border = mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()
    exact = None if touches_border else digital_disc(mask, circle)
    return replace(exact or circle, stray_px=stray)
