"""The fit's objective rendered by bumpfit's deterministic shader.

How one evaluation is laid out (measured in README's profile table): the camera rays do not
depend on the height, so they are traced once, and only the pixels that lie wholly on the
surface (and inside the caller's mask) are kept. Each sub-sample of a kept pixel is one lane,
a pixel's side by side; each lane's normal is computed once and shared by every light, block
sums average a pixel's lanes, and one reduction per view sums the loss. Lights are opaque
kernel inputs (one array a view, pack_lights), not literals, so problems that differ only in
their light positions reuse one compiled kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace

import drjit as dr
import numpy as np

from .._render.env_lighting import lighting_of
from .._render.shader import Hits, environment_term, render, shade, shade_normals, to_numpy, trace
from .._scene.height import FootprintMean, HeightField
from .._scene.scene import DirectionalLight, PointLight
from .._base.backend import aligned_float, opaque3
from .._base.errors import BumpfitError
from .config import FitConfig
from .objective import Objective, _residual_loss
from .observe import observed_mask


def pack_lights(lights, T):
    """The lights' vectors (each field of each light, 3 floats) as one opaque device Float, read
    back by unpack_lights. A frozen loss walks every array it is given on every call (~0.3 us
    each here): a view's 8 lights as size-1 vectors were 48 of its ~100 inputs, more than the
    one array and the small kernel that unpacks it cost (README: the profile)."""
    values = [float(c) for light in lights for f in fields(light)
              for c in np.broadcast_to(np.asarray(getattr(light, f.name), float), 3)]
    pack = aligned_float(T, np.asarray(values or [0.0], np.float32))
    dr.make_opaque(pack)
    return pack


def unpack_lights(lights, pack, T):
    """``lights`` (host values) with their vectors read from ``pack`` (pack_lights), evaluated
    in one kernel of one lane: a kernel that shades with them then reads one scalar each, where
    gathers left in it would run on every lane."""
    scalars = [dr.gather(T.Float, pack, i) for i in range(3 * sum(len(fields(light)) for light in lights))]
    dr.eval(scalars)
    it = iter(scalars)
    return [type(light)(**{f.name: T.Array3(next(it), next(it), next(it)) for f in fields(light)})
            for light in lights]


def device_light(light, T):
    """The light with its vectors as opaque device values (kernel inputs, not literals)."""
    if isinstance(light, PointLight):
        return PointLight(position=opaque3(light.position, T), intensity=opaque3(light.intensity, T))
    if isinstance(light, DirectionalLight):
        return DirectionalLight(direction=opaque3(light.direction, T), irradiance=opaque3(light.irradiance, T))
    return light


def whole_pixels(hits, camera, T):
    """(H, W) bool: pixels wholly on the surface or wholly off it. Silhouette pixels, part
    surface and part background, depend on how the target was antialiased, which the model does
    not know; a pixel whose sub-samples all agree may still be cut by the silhouette between
    them, so its four neighbours must agree with it too."""
    n = hits.supersample ** 2
    hit = np.array(hits.hit, dtype=bool).reshape(camera.height * camera.width, n)
    coverage = hit.mean(1).reshape(camera.height, camera.width)
    pad = np.pad(coverage, 1, mode="edge")
    nb = np.stack([pad[1:-1, :-2], pad[1:-1, 2:], pad[:-2, 1:-1], pad[2:, 1:-1], coverage])
    return (nb.min(0) == nb.max(0)) & ((coverage == 0) | (coverage == 1))


@dataclass
class ViewSamples:
    """The pixels of one camera that enter the loss: ``hits`` holds the geometry of their
    sub-samples, ``block`` consecutive lanes per pixel."""
    pixels: np.ndarray          # flat indices of the loss's pixels in the frame
    hits: Hits                  # one lane per sub-sample, width len(pixels) * block
    surface_pixels: int         # whole surface pixels in the loss (len(pixels))
    whole_pixels: int           # whole pixels, surface or background (the loss's normaliser)
    block: int = 1              # sub-samples per pixel: consecutive lanes of ``hits``
    neighbours: list = None     # with the pixel-area correction only: UInt per direction (left, right,
                                # up, down), the index in ``pixels`` of each pixel's neighbour, or its
                                # own where the neighbour is not in the loss
    footprint: tuple = None     # pixel_area "slopes" only: (dx, dy), Array2 per lane, the change of
                                # (u, v) per pixel across and down (FootprintMean)


def lane_neighbours(pixels, width, height, T):
    """For the pixels at flat frame indices ``pixels``: the index (in ``pixels``) of each one's
    left, right, upper and lower neighbour, its own where the neighbour is not among them, as
    opaque Dr.Jit indices (kernel inputs a frozen loss may read)."""
    index_of = np.full(width * height, -1, np.int64)
    index_of[pixels] = np.arange(len(pixels))
    col, row = pixels % width, pixels // width
    own = np.arange(len(pixels))
    out = []
    for dc, dr_ in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        c, r = col + dc, row + dr_
        inside = (c >= 0) & (c < width) & (r >= 0) & (r < height)
        nb = np.where(inside, index_of[np.clip(r, 0, height - 1) * width + np.clip(c, 0, width - 1)], -1)
        out.append(T.UInt(np.where(nb >= 0, nb, own).astype(np.uint32)))
    dr.make_opaque(out)
    return out


def area_corrected(value, neighbours, weight):
    """A pixel's average over its area from samples at pixel centres, to second order: the
    area mean of f is f + h^2/24 (f_xx + f_yy) for a pixel of side h, and the five-point
    Laplacian over the neighbouring lanes gives h^2 (f_xx + f_yy) (``weight`` = 1/24 for one
    sample per pixel, 1/(24 s^2) for s x s sub-samples). A missing neighbour adds nothing.
    (Correcting the targets instead, t - h^2/24 lap t once, would cost nothing per iteration,
    but it amplifies their noise 1.37x in variance and helped far less: README.)"""
    T = type(value)         # (``value`` evaluated: gathering from an expression recomputes it per neighbour)
    total = sum((dr.gather(T, value, idx) for idx in neighbours[1:]), dr.gather(T, value, neighbours[0]))
    return value + weight * (total - 4.0 * value)


def texel_order(uv, texels):
    """The order of lanes at lat-long coordinates ``uv`` ((N, 2) numpy) that puts them row by
    row of the (H, W) texel grid, by the texel at the corner of their bilinear footprint
    (raster order among equals). The height lookup's backward pass scatter-adds each lane's
    gradient into its texels in Dr.Jit's packet loop, one pass per distinct texel among a
    packet's 16 lanes: lanes that share texels side by side make fewer passes. Measured on the
    bilinear lookup's four scatter-adds alone (README): 137k lanes (512^2) 0.50 -> 0.17 ms,
    34k (256^2) 0.19 -> 0.09 ms, 8.3k (128^2) 0.070 -> 0.053 ms against the frame's order."""
    H, W = texels
    col = np.floor(uv[:, 0] * W - 0.5).astype(np.int64)
    row = np.floor(uv[:, 1] * H - 0.5).astype(np.int64)
    return np.lexsort((col, row))


def pixel_footprints(scene, pixels, T, supersample=1):
    """(dx, dy): per pixel, the change of its (u, v) per pixel across and down, from the 2 x 2
    sub-samples' hits (half a pixel apart), u's wrap taken out. With ``supersample`` s > 1: per
    sub-sample lane (s x s a pixel, side by side), each the 1 / s of its pixel's."""
    idx = T.UInt((np.asarray(pixels)[:, None] * 4 + np.arange(4)).ravel().astype(np.uint32))
    uv = trace(scene, T, 2, lanes=idx).sp.uv
    u = np.array(uv.x, np.float64).reshape(-1, 4)
    v = np.array(uv.y, np.float64).reshape(-1, 4)
    u = u[:, :1] + (u - u[:, :1] + 0.5) % 1.0 - 0.5         # the seam: u about the first sub-sample
    # sub-samples (0, 1) on the top row, (2, 3) below; each pair is half a pixel apart
    dx = [((c[:, 1] + c[:, 3]) - (c[:, 0] + c[:, 2])) for c in (u, v)]
    dy = [((c[:, 2] + c[:, 3]) - (c[:, 0] + c[:, 1])) for c in (u, v)]
    per_lane = [[np.repeat(c / supersample, supersample ** 2) for c in w] for w in (dx, dy)]
    return tuple(T.Array2(T.Float(a.astype(np.float32)), T.Float(b.astype(np.float32))) for a, b in per_lane)


FOOTPRINT_GRID = 4   # pixel_area "slopes": the points a pixel's footprint mean reads, per side


def footprint_grid(supersample):
    """Points per side of a sub-sample's footprint mean: FOOTPRINT_GRID per side of the pixel
    in all, shaded at each of its supersample x supersample sub-samples (at least one)."""
    return max(1, -(-FOOTPRINT_GRID // supersample))


def view_samples(scene, T, supersample=1, pixel_mask=None, min_view_cos=0.0, neighbours=False,
                 texels=None, stride=1, offset=0, footprint=False) -> ViewSamples:
    """The loss's lanes of ``scene``'s camera: whole surface pixels, within ``pixel_mask``, and
    seen at n . v >= ``min_view_cos`` on the smooth surface at every sub-sample (grazing views
    are where bump mapping and any BRDF model are least right: a path tracer's Fresnel rim, the
    silhouette). ``neighbours``: also each pixel's four neighbours (the pixel-area correction
    reads them). ``texels``: the (H, W) height map the lanes will look up, to order the pixels
    by texel (texel_order; None: the frame's raster order); every reader goes through
    ``pixels``, so the order changes costs, not results. ``stride``, ``offset``: only every
    stride-th of those pixels in that order from the offset-th on (a subset spread over the
    surface; the strides' offsets part the pixels; the whole-pixel count, the loss's
    normaliser, scaled alike). The full frame is traced only for its
    hit mask (and n . v); the lanes' geometry is traced again on the lanes alone: the full
    frame's, kept while the lanes were gathered from it, set the problem's peak memory (24
    floats a sample: 25 MB at 512^2)."""
    camera = scene.camera
    hits = trace(scene, T, supersample)
    whole = whole_pixels(hits, camera, T)
    if pixel_mask is not None:      # (H, W) bool: pixels the caller trusts (a capture's mask)
        whole &= np.asarray(pixel_mask, bool)
    n = hits.supersample ** 2
    on_surface = np.array(hits.hit, dtype=bool).reshape(-1, n).all(1)
    if min_view_cos > 0.0:
        ndv = -np.array(dr.dot(hits.sp.n, hits.d), dtype=np.float64).reshape(-1, n).min(1)
        on_surface &= ndv >= min_view_cos
    pixels = np.flatnonzero(whole.ravel() & on_surface)
    if texels is not None and pixels.size:
        uv = np.stack([np.array(c, dtype=np.float64).reshape(-1, n)[pixels, 0] for c in (hits.sp.uv.x, hits.sp.uv.y)], 1)
        pixels = pixels[texel_order(uv, texels)]
    whole_count = int(whole.sum())
    if stride > 1 and pixels.size:
        kept = pixels[offset % stride::stride]
        whole_count = max(int(round(whole_count * kept.size / pixels.size)), 1)
        pixels = kept
    # one lane per sub-sample, a pixel's n sub-samples side by side (the trace's own order): one
    # shading expression for all of them, averaged by block sums. Unrolled per lane instead, the
    # kernels grew with n^2 and 2 x 2 sub-samples cost 5.6x one (and 52 s to record), not 4x
    del hits
    idx = T.UInt((pixels[:, None] * n + np.arange(n)).ravel().astype(np.uint32))
    traced = trace(scene, T, supersample, lanes=idx)
    sub, d = traced.sp, traced.d
    dr.eval(sub.p, sub.p_u, sub.p_v, sub.n, sub.n_u, sub.n_v, sub.uv, d)
    pixel_id, sub_sample = traced.pixel_id, (traced.sub_sample if n > 1 else 0)
    hit = dr.full(T.Bool, True, len(pixels) * n)
    dr.make_opaque(hit, pixel_id, sub_sample)   # evaluated: a frozen loss captures them
    lanes = Hits(d=d, hit=hit, sp=sub, supersample=1, width=len(pixels) * n, height=1, samples_per_pixel=n,
                 pixel_id=pixel_id, sub_sample=sub_sample)
    prints = None
    if footprint and pixels.size:
        prints = pixel_footprints(scene, pixels, T, int(supersample))
        dr.make_opaque(prints)
    return ViewSamples(pixels=pixels, hits=lanes, surface_pixels=len(pixels), whole_pixels=whole_count,
                       block=n, neighbours=lane_neighbours(pixels, camera.width, camera.height, T) if neighbours else None,
                       footprint=prints)


NOISE_WINDOW = 9           # pixels: the noise estimate's window side (9 x 9: ~80 pixels x images x channels)
PIXEL_NOISE_FLOOR = 0.3    # reweigh_by_pixel_variance: the variance its model does not see, times its median
NOISE_WEIGHT_CLIP = 20.0   # the noise weights' range about their median: a pixel whose spread is ~0 (a
                           # window of few lanes) must not take the loss over
HEIGHT_PRIOR_FLOOR = 1e-3  # set_height_prior: the least prior variance (D units squared), height and slopes


def _window_mean(values, pixels, camera):
    """``values`` (one per lane, at flat frame indices ``pixels``) averaged over a window of
    NOISE_WINDOW pixels about each lane, over the lanes only."""
    from scipy.ndimage import uniform_filter
    frame = np.zeros(camera.height * camera.width)
    count = np.zeros_like(frame)
    frame[pixels], count[pixels] = values, 1.0
    shape = (camera.height, camera.width)
    total = uniform_filter(frame.reshape(shape), NOISE_WINDOW, mode="constant").ravel()[pixels]
    return total / np.maximum(uniform_filter(count.reshape(shape), NOISE_WINDOW, mode="constant").ravel()[pixels], 1e-12)


def _stacked(images):
    """Per-image Array3 over the lanes as one numpy array, images x lanes x 3 (float64)."""
    return np.stack([np.stack([np.array(img[c], dtype=np.float64) for c in range(3)], -1) for img in images])


def _weight_spread(weights):
    """The noise weights' 5th, 50th and 95th percentile over every lane (None without any)."""
    return [float(q) for q in np.percentile(np.concatenate(weights), [5, 50, 95])] if weights else None


def _broadcast(v, width, T):
    """A one-element Dr.Jit value as a ``width``-lane copy, by a gather: adding it to a wide
    array instead would resize the unevaluated value itself in place (seen here), which breaks
    the next view of another width."""
    return dr.gather(type(v), v, dr.zeros(T.UInt, width))


def _opaque_material(m, T):
    """The material with its numbers (a fitted albedo, ks, shininess, index, falloff) as opaque
    Dr.Jit scalars: as literals they are folded into the unfrozen renders' kernels, which then
    compile anew for every fitted value (a fit's final renders took ~30 s of its 72 s on an
    AVX2 machine, cached or not)."""
    from dataclasses import fields
    # a zero stays a literal: the shader leaves out a term whose weight is a literal zero (ks, kr)
    number = lambda v: isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and v != 0
    opaque = lambda v: dr.opaque(T.Float, float(v)) if number(v) else v
    changes = {f.name: opaque(getattr(m, f.name)) for f in fields(m) if number(getattr(m, f.name))}
    if isinstance(m.albedo, (list, tuple, np.ndarray)) and np.ndim(m.albedo) == 1:
        changes["albedo"] = opaque3(m.albedo, T)
    if isinstance(m.falloff, (list, tuple)):
        changes["falloff"] = [opaque(k) for k in m.falloff]
    return replace(m, **changes) if changes else m


def _spread(scene, width, T):
    """The scene with its material's Dr.Jit scalars (fitted ks, shininess, index, albedo) and the
    environment's fitted scale spread to the lanes once: each use of a one-element
    differentiable value in a wide expression otherwise costs the backward pass a reduction of
    its own (measured: 4x slower with a fitted index)."""
    from dataclasses import fields
    m = scene.material
    changes = {f.name: _broadcast(getattr(m, f.name), width, T) for f in fields(m)
               if isinstance(getattr(m, f.name), dr.ArrayBase) and dr.width(getattr(m, f.name)) == 1}
    if isinstance(m.falloff, (list, tuple)):
        changes["falloff"] = [_broadcast(k, width, T) if isinstance(k, dr.ArrayBase) and dr.width(k) == 1 else k
                              for k in m.falloff]
    if changes:
        scene = replace(scene, material=replace(m, **changes))
    env = scene.environment
    if env is not None and isinstance(env.scale, dr.ArrayBase) and dr.width(env.scale) == 1:
        scene = replace(scene, environment=env.with_frame(scale=_broadcast(env.scale, width, T)))
    return scene


@dataclass
class View:
    """One camera's share of the problem: its scene (camera, environment turned with the
    turntable), loss lanes, and the images taken from it. Its full-frame hits are traced again
    when asked for (ShaderProblem.view_hits): kept, they doubled a fit's peak memory."""
    scene: object
    samples: ViewSamples
    images: list                # indices into the problem's targets
    lights: list                # the lights of those images, host values
    light_pack: object          # their vectors on the device (pack_lights; device_lights() reads them)
    targets: list               # per image, Array3 over the lanes
    weights: list = None        # per image, Float over the lanes (cfg.noise_weight, cfg.reweigh_at), or None
    prior_weights: list = None  # cfg.reweigh_at: per image, the weights before reweigh_by_noise (numpy)

    fixed_inputs: tuple = field(default=(), repr=False)   # set by __post_init__ (below)

    # What a frozen loss traverses on every call to find its inputs: the arrays the loss reads,
    # nothing else. The host values (scene, lights, camera) are fixed when the view is made and
    # enter the recording as constants; traversing them cost ~0.2 ms a call. The arrays of the
    # lanes, lights and targets, never replaced once the view is made, are traversed as one flat
    # tuple: Dr.Jit walking their ~20 dataclasses (a light, the lanes' hits and surface points)
    # cost ~0.05 ms a call, a sixth of an iteration at 128^2 (bench `iteration_cost`). The
    # weights (replaced by reweighing) and the environment are read where they are.
    DRJIT_STRUCT = {"fixed_inputs": tuple, "weights": object, "environment": object}

    _FIXED = ("samples", "light_pack", "targets")

    def __post_init__(self):
        self.fixed_inputs = tuple(array_leaves(tuple(getattr(self, name) for name in self._FIXED)))

    def __setattr__(self, name, value):
        if name in self._FIXED and self.__dict__.get("fixed_inputs"):
            # a frozen loss would go on replaying the arrays it was recorded with
            raise AttributeError(f"View.{name} is fixed once the view is made (a frozen loss reads it through "
                                 "fixed_inputs); make a new problem instead")
        super().__setattr__(name, value)

    @property
    def environment(self):
        return self.scene.environment

    def device_lights(self, T):
        """The view's lights as device values, unpacked from light_pack (one small kernel)."""
        return unpack_lights(self.lights, self.light_pack, T)


def array_leaves(tree, out=None):
    """The Dr.Jit arrays in ``tree`` (lists, tuples, dataclasses), depth first; anything else
    (numpy arrays, ints) is skipped: it enters a recording as a constant."""
    out = [] if out is None else out
    if dr.is_array_v(tree):
        out.append(tree)
    elif isinstance(tree, (list, tuple)):
        for item in tree:
            array_leaves(item, out)
    elif is_dataclass(tree) and not isinstance(tree, type):
        for f in fields(tree):
            array_leaves(getattr(tree, f.name), out)
    return out


def _view_key(camera, rotation):
    return (repr(camera), None if rotation is None else np.round(np.asarray(rotation, float), 9).tobytes())


class ShaderProblem(Objective):
    """Loss and gradient of the shader's images against the targets, for one resolution.

    ``cameras`` / ``env_rotations``: per image, its own camera and the environment's rotation
    (a turntable view), or None for the scene's. Images that share both form one view, whose
    rays are traced once; the cost is one kernel per view, linear in the number of images.

    ``pixel_stride``, ``pixel_offset``: the loss reads only every stride-th of a view's pixels
    (view_samples); ``huber_knee``: Huber's knee in radiance, where already known (such a subset
    takes the whole problem's, so that both minimise the same loss per pixel)."""

    freezable = True
    DRJIT_STRUCT = {"views": list, "height_prior_weights": object, "loss_constants": object}

    def __init__(self, scene, lights, targets, height_scale, cfg: FitConfig, T, pixel_mask=None, cameras=None,
                 env_rotations=None, pixel_stride=1, pixel_offset=0, huber_knee=None):
        self.scene, self.lights, self.cfg, self.T = scene, lights, cfg, T
        self.height_scale = float(height_scale)
        self.wrap_u = scene.surface.wrap_u
        n = len(targets)
        cameras = list(cameras) if cameras is not None else [None] * n
        env_rotations = list(env_rotations) if env_rotations is not None else [None] * n
        groups = {}
        for k in range(n):
            cam = cameras[k] or scene.camera
            groups.setdefault(_view_key(cam, env_rotations[k]), (cam, env_rotations[k], []))[2].append(k)
        if pixel_mask is not None and len(groups) > 1:
            raise BumpfitError("a pixel mask applies to targets taken from one camera")
        self.views = []
        for cam, rotation, images in groups.values():
            vscene = replace(scene, camera=cam)
            if scene.environment is not None and rotation is not None:
                # several views: an unturned room reads its rotation too, so that every view
                # shares one kernel (see _Rotated._init_frame)
                vscene = replace(vscene, environment=scene.environment.with_frame(
                    to_world=np.asarray(rotation, float)[:3, :3], opaque_identity=len(groups) > 1))
            samples = view_samples(vscene, T, cfg.supersample, pixel_mask, cfg.min_view_cos,
                                   neighbours=cfg.pixel_area == "corrected", texels=cfg.schedule[-1],
                                   stride=pixel_stride, offset=pixel_offset, footprint=cfg.pixel_area == "slopes")
            idx = samples.pixels
            tg = [T.Array3(*(aligned_float(T, targets[k].reshape(-1, 3)[idx, c]) for c in range(3)))
                  for k in images]
            dr.make_opaque(tg)
            weights = None
            if cfg.noise_weight > 0:
                # noise grows with brightness (a photograph's shot noise, a path tracer's variance):
                # each residual weighed by 1 / (1 + K Y / Y_mean), Y the target's brightness (the
                # mean: a median can be 0 where the light leaves half the lanes dark)
                lum = [targets[k].reshape(-1, 3)[idx].mean(1) for k in images]
                ref = max(float(np.mean(np.concatenate(lum))), 1e-12) if idx.size else 1.0
                weights = [aligned_float(T, 1.0 / (1.0 + cfg.noise_weight * np.maximum(y, 0.0) / ref))
                           for y in lum]
            elif cfg.reweigh_at:        # ones until reweigh_by_noise: a frozen loss keeps one layout
                weights = [dr.full(T.Float, 1.0, len(idx)) for _ in images]
            if weights is not None:
                dr.make_opaque(weights)
            vlights = [lights[k] for k in images]
            if vscene.environment is not None:       # computed now: a frozen loss may only read what exists
                lighting_of(vscene.environment, cfg.env)
            self.views.append(View(scene=vscene, samples=samples, images=images, lights=vlights,
                                   light_pack=pack_lights(vlights, T), targets=tg,
                                   weights=weights, prior_weights=[np.array(w, dtype=np.float64) for w in weights]
                                   if cfg.reweigh_at else None))
        # cfg.height_prior: the prior's weights on the height and on its slopes, 0 until
        # set_height_prior (opaque: a frozen loss reads them as inputs)
        self.height_prior_weights = dr.opaque(T.Array2, 0.0)
        self.noise_level = None         # reweigh_by_noise: the weighted residual's noise variance per value
        # normalised as before compaction: per whole pixel (surface or background), image and channel
        self.n_values = max(sum(float(v.samples.whole_pixels) * len(v.images) for v in self.views), 1.0) * 3
        # Huber's knee in radiance: relative to the targets' mean over the loss's lanes, so that
        # it follows the photographs' exposure (only the Huber loss reads it)
        self.huber_delta = huber_knee
        if cfg.loss == "huber" and huber_knee is None:
            lane_sum = sum(float(dr.sum(dr.sum(t))[0]) for v in self.views for t in v.targets)
            lanes = sum(3.0 * v.samples.surface_pixels * len(v.images) for v in self.views)
            self.huber_delta = cfg.huber_delta * max(lane_sum / max(lanes, 1.0), 1e-12)
        # the loss's normaliser and Huber's knee as opaque inputs, not literals folded into the
        # kernels: a problem on a subset of the pixels (pixel_stride) then replays the same
        # kernels, compiled once, where literals would compile them all again
        self.loss_constants = dr.opaque(T.Array2, (1.0 / self.n_values, self.huber_delta or 1.0))

    def _trace(self, scene):
        hits = trace(scene, self.T, self.cfg.supersample)
        dr.eval(hits.hit, hits.d, hits.sp.p, hits.sp.p_u, hits.sp.p_v, hits.sp.n, hits.sp.n_u, hits.sp.n_v, hits.sp.uv)
        return hits

    def view_hits(self, view):
        """A view's full-frame hits (observability, final renders): the analytic trace, again."""
        return self._trace(view.scene)

    @property
    def hits(self):
        """The first view's hits (single-camera callers)."""
        return self.view_hits(self.views[0])

    def height_field(self, values, shape):
        return HeightField.from_values(values, shape, self.height_scale, self.wrap_u, T=self.T)

    def _with(self, view, values, shape, material, env_scale=None):
        scene = replace(view.scene, height=self.height_field(values, shape))
        if env_scale is not None:
            scene = replace(scene, environment=scene.environment.with_frame(scale=env_scale))
        return replace(scene, material=material) if material is not None else scene

    def render(self, values, shape, material=None, env_scale=None, only=None):
        """Full-frame images under every light, in the targets' order (for outputs); with
        ``only`` (image indices), just those, None in the other places."""
        out = [None] * sum(len(v.images) for v in self.views)
        wanted = set(range(len(out))) if only is None else set(only)
        for v in self.views:
            picked = [(k, light) for k, light in zip(v.images, v.lights) if k in wanted]
            if not picked:
                continue
            hits = self.view_hits(v)
            scene = self._with(v, values, shape, material, env_scale)
            scene = _spread(replace(scene, material=_opaque_material(scene.material, self.T)), dr.width(hits.hit), self.T)
            imgs = render(scene, normal_model=self.cfg.normal_model, scheme=self.cfg.scheme,
                          lights=[light for _, light in picked], hits=hits, T=self.T, env_options=self.cfg.env)
            for (k, _), img in zip(picked, imgs):
                out[k] = to_numpy(img, v.scene.camera)
        return out

    def render_numpy(self, values, shape, material=None, env_scale=None, only=None):
        return self.render(values, shape, material, env_scale, only)

    def observation(self, shape, policy):
        """Union over views of the observed texels, and the coverage map: per texel, how many
        (view, light) pairs see and light it (see _fit/observe)."""
        mask = np.zeros(shape, bool)
        coverage = np.zeros(shape, int)
        for v in self.views:
            m, _, count = observed_mask(self.view_hits(v), v.lights, shape, self.wrap_u, policy, self.T,
                                        with_coverage=True)
            mask |= m
            coverage += count
        return mask, coverage

    def pixel_radiance(self, view, scene, split=False):
        """Per lane and light of one view: the pixel's mean radiance (Array3 over the lanes).
        With ``split``, two lists: the diffuse part per unit albedo and the rest (lobe, mirror),
        so that a constant albedo can be solved for in closed form (see ``loss``)."""
        sums = self.sample_radiance(view, scene, split)
        n = view.samples.block
        if n > 1:
            dr.eval(sums)       # all in one kernel: each block sum would otherwise recompute them
            sums = [[type(s)(*(dr.block_sum(c, n) for c in s)) for s in row] for row in sums]
        out = [[s / n for s in row] for row in sums]
        return out if split else out[0]

    def sample_radiance(self, view, scene, split=False):
        """As ``pixel_radiance``, per sub-sample (``block`` consecutive lanes a pixel), as rows:
        [per light] or, with ``split``, [diffuse per unit albedo per light, the rest per light]."""
        T, cfg = self.T, self.cfg
        scene = _spread(scene, view.samples.surface_pixels * view.samples.block, T)
        K = len(view.lights)
        sums = [[None] * K, [None] * K] if split else [[None] * K]     # per part and light, per lane
        hs = view.samples.hits
        if view.samples.footprint is not None and scene.height is not None:
            scene = replace(scene, height=FootprintMean(scene.height, *view.samples.footprint,
                                                        n=footprint_grid(cfg.supersample)))
        normal, _ = shade_normals(scene, hs, T, cfg.normal_model, cfg.scheme)
        # every lane hits the surface (the background is never here); one evaluation of each
        # term gives both parts of the split
        env = environment_term(scene, hs, normal, T, cfg.env, parts=split)
        env = None if env is None else (env if split else (env,))
        for k, light in enumerate(view.device_lights(T)):
            rad = shade(scene, hs, normal, light, T, parts=split)
            for p, part in enumerate(rad if split else (rad,)):
                sums[p][k] = part + env[p] if env is not None else part
        return sums

    def pixel_variance(self, values, shape, material=None, env_scale=None):
        """Per view, per image (numpy, one value per lane, None for a view without sub-samples):
        the variance of the model's radiance over each pixel's sub-samples, the channels
        averaged. A target that averages its pixel by N random samples (a path tracer's film)
        errs by about this over N: its antialiasing noise, which is uneven (highlight edges,
        the bilinear height's kinks at texel edges), and which the model predicts itself."""
        T, projected = self.T, self.cfg.fit_albedo == "constant"
        out = []
        with dr.suspend_grad():
            albedo = self.solve_albedo(values, shape, material, env_scale)[0] if projected else None
            for view in self.views:
                n = view.samples.block
                if not view.samples.surface_pixels or n < 2:
                    out.append(None)
                    continue
                rows = self.sample_radiance(view, self._with(view, values, shape, material, env_scale), split=projected)
                samples = [albedo * s + r for s, r in zip(*rows)] if projected else rows[0]
                dr.eval(samples)
                owner = dr.arange(T.UInt, dr.width(samples[0])) // n       # each sub-sample's pixel
                per_image = []
                for img in samples:
                    var = 0.0
                    for c in range(3):
                        mean = dr.block_sum(img[c], n) / n
                        dev = img[c] - dr.gather(T.Float, mean, owner)     # two passes: no cancellation
                        var = var + dr.block_sum(dev * dev, n) / (3 * (n - 1))
                    per_image.append(np.array(var, dtype=np.float64))
                out.append(per_image)
        return out

    def reweigh_by_pixel_variance(self, values, shape, material=None, env_scale=None):
        """Weigh each pixel's residual by 1 / (v + v0), v the model's own variance over the
        pixel's sub-samples (``pixel_variance``: the targets' antialiasing noise, to the scale
        of their samples) and v0 PIXEL_NOISE_FLOOR times its median over the lit pixels, for the
        noise and model error it does not see (the floor 0.3: best of 0.03-3 on the bench's
        targets, README). A pixel of that median variance weighs 1 in every image, so that views
        and lights keep their relative weights; dark pixels (no light, no noise) weigh
        (1 + floor) / floor. Returns the weights' spread (5th, 50th, 95th percentile), or None
        without sub-samples."""
        per_view = self.pixel_variance(values, shape, material, env_scale)
        every = [v for images in per_view if images is not None for v in images]
        if not every:
            return None
        lit = np.concatenate(every)
        lit = lit[lit > 0]          # pixels the light does not reach vary by nothing: not the noise's scale
        if not lit.size:
            return None
        typical = float(np.median(lit))
        v0 = PIXEL_NOISE_FLOOR * typical
        scale = 1.0 / (typical + v0)            # a pixel of the median variance weighs 1
        spread = []
        for view, images in zip(self.views, per_view):
            if images is None or view.prior_weights is None:
                continue
            ws = [np.clip(1.0 / (v + v0) / scale, 1.0 / NOISE_WEIGHT_CLIP, NOISE_WEIGHT_CLIP) for v in images]
            self._set_noise_weights(view, ws)
            spread += ws
        return _weight_spread(spread)

    def solve_albedo(self, values, shape, material=None, env_scale=None):
        """The constant RGB albedo that best explains the targets (linear least squares, per
        channel), given the height and the rest of the material: the images are a S + R with S
        the diffuse shading per unit albedo, so a = sum (T - R) S / sum S^2. Returns it and,
        per view, the split radiance."""
        num, den, split = [0.0] * 3, [0.0] * 3, []
        for view in self.views:
            if not view.samples.surface_pixels:
                split.append(None)
                continue
            S, R = self.pixel_radiance(view, self._with(view, values, shape, material, env_scale), split=True)
            dr.eval(S, R)       # one kernel per view: each reduction below would recompute them
            split.append((S, R))
            for k, (s_k, r_k, t_k) in enumerate(zip(S, R, view.targets)):
                w_k = view.weights[k] if view.weights is not None else 1.0
                for c in range(3):
                    num[c] = num[c] + dr.sum(w_k * (t_k[c] - r_k[c]) * s_k[c])
                    den[c] = den[c] + dr.sum(w_k * s_k[c] * s_k[c])
        T = self.T
        albedo = T.Array3(*(dr.fmax(n_ / dr.maximum(d_, 1e-30), 1e-4) for n_, d_ in zip(num, den)))
        return albedo, split

    def residuals(self, images, targets):
        """Per image of a view, model minus target. With ``shared_weight`` w < 1 and several
        images, each residual is split into its part shared by the view's images (their mean:
        the environment's light, anything that does not follow the moving light) and the rest,
        and the shared part is weighted by w: w = 1 is the plain residual (the split is
        orthogonal for L2), w = 0 fits what the moving light changes and nothing the
        environment model could get wrong."""
        w, K = self.cfg.shared_weight, len(images)
        res = [img - tgt for img, tgt in zip(images, targets)]
        if w == 1.0 or K < 2:
            return res
        mean = sum(res[1:], res[0]) / K
        return [r - (1.0 - w) * mean for r in res]

    def model_images(self, values, shape, material=None, env_scale=None):
        """Per view, the model's images over its lanes (None for a view with no lane). With a
        constant albedo to recover, the albedo solved in closed form (see ``loss``)."""
        cfg = self.cfg
        projected = cfg.fit_albedo == "constant"
        if projected:
            albedo, split = self.solve_albedo(values, shape, material, env_scale)
        out = []
        for v_index, view in enumerate(self.views):
            if not view.samples.surface_pixels:
                out.append(None)
                continue
            if projected:
                S, R = split[v_index]
                images = [albedo * s_k + r_k for s_k, r_k in zip(S, R)]
            else:
                images = self.pixel_radiance(view, self._with(view, values, shape, material, env_scale))
            if cfg.pixel_area == "corrected":
                # the images' area means (the albedo above was solved from the centres: a
                # second-order difference, and half the gathers)
                dr.eval(images)     # all in one kernel: each gather would otherwise recompute them
                w = 1.0 / (24.0 * view.samples.block)       # h^2 / 24 with h the sub-samples' spacing
                images = [area_corrected(img, view.samples.neighbours, w) for img in images]
            out.append(images)
        return out

    def _evaluated_images(self, values, shape, material=None, env_scale=None):
        """``model_images`` without gradients, evaluated (for host-side statistics)."""
        with dr.suspend_grad():
            per_view = self.model_images(values, shape, material, env_scale)
            dr.eval([images for images in per_view if images is not None])
        return per_view

    def reweigh_by_noise(self, values, shape, material=None, env_scale=None):
        """Weigh each pixel's residual by its inverse noise variance (iteratively reweighted
        least squares, the maximum-likelihood weights for Gaussian noise of varying variance),
        estimated at the current fit: a view's images differ only in the moving light, so their
        residuals' spread about the view's mean residual is the targets' noise (a path tracer's
        varies ~25x over the sphere, README), averaged over a window of pixels and normalised to
        a median of 1. Views of one image keep their weights. Returns the weights' spread (5th,
        50th, 95th percentile over every lane)."""
        spread, noise_sum, noise_count = [], 0.0, 0
        for view, images in zip(self.views, self._evaluated_images(values, shape, material, env_scale)):
            K = len(view.images)
            if images is None or K < 2 or view.prior_weights is None:
                continue
            res = _stacked([img - tgt for img, tgt in zip(images, view.targets)])
            var = ((res - res.mean(0)) ** 2).mean((0, 2)) * K / (K - 1)
            local = _window_mean(var, view.samples.pixels, view.scene.camera)
            local = local / max(float(np.median(local)), 1e-30)
            w = np.clip(1.0 / np.maximum(local, 1e-30), 1.0 / NOISE_WEIGHT_CLIP, NOISE_WEIGHT_CLIP)
            self._set_noise_weights(view, [w] * len(view.prior_weights))
            spread.append(w)
            noise_sum, noise_count = noise_sum + K * float(np.sum(w * var)), noise_count + K * w.size
        # what one value of the weighted loss carries of noise (the loss's unit of variance)
        self.noise_level = noise_sum / noise_count if noise_count else None
        return _weight_spread(spread)

    def set_height_prior(self, values, shape, observed, factor):
        """Turn on cfg.height_prior: a zero-mean Gaussian prior on the height D (D units; ``values``
        the current fit, centred on the observed texels as the pyramid composes it) whose
        precision is a I + b L (L the texel differences' Laplacian): one term on the height, one
        on its slopes. The loss is the weighted squared residual per value, so with c the noise
        variance per value that reweigh_by_noise measured, n the loss's values and N the texels,
        a prior of variance s^2 per texel adds c N / (n s^2) x mean(D^2) and one of variance g^2
        per texel difference c N / (n g^2) x mean(dD_u^2 + dD_v^2); each weight is ``factor``
        times that. s^2 and g^2 are the fitted height's own spreads over the observed texels
        now (under noise over-estimates: weaker priors than the truth's would be). Why both:
        shading reads slopes, so the noise piles up in the long wavelengths, which the first
        term pins; the second keeps the short ones from following the noise (README). The
        weights are L2's; Huber's loss (the material stated) takes them as they are. Returns
        {"height_weight", "slope_weight", "noise_level", "height_spread", "slope_spread"}, or
        None without a noise reading or an observed texel."""
        if not self.noise_level or not observed.any():
            return None
        d = np.array(values, dtype=np.float64).reshape(shape)
        du, dv = self.height_field(values, shape).derivative_buffers("backward")
        slopes = (np.array(du, np.float64) ** 2 + np.array(dv, np.float64) ** 2).reshape(shape)
        # floored: a fit read before its height has grown would get a prior that holds it flat
        # (the floor, rms 3% of height_scale, is under every spread the twelve cases of README's
        # table read: 0.009-0.056 for the height, 0.003-0.014 for its texel differences)
        height_spread = max(float(np.mean(d[observed] ** 2)), HEIGHT_PRIOR_FLOOR)
        slope_spread = max(float(np.mean(slopes[observed]) / 2), HEIGHT_PRIOR_FLOOR)   # per difference, u or v
        unit = factor * self.noise_level * d.size / self.n_values
        out = {"height_weight": unit / height_spread, "slope_weight": unit / slope_spread,
               "noise_level": self.noise_level, "height_spread": height_spread, "slope_spread": slope_spread}
        self.restore_height_prior(out)
        return out

    def restore_height_prior(self, prior):
        """Set the prior's weights (set_height_prior's, or a checkpoint's copy of them)."""
        self.height_prior_weights = dr.opaque(self.T.Array2, (float(prior["height_weight"]),
                                                               float(prior["slope_weight"])))

    def moving_light_snr(self, values, shape, material=None, env_scale=None):
        """What the moving light gives the fit against the targets' noise, at the fit: a view's
        images differ only in the light, so the targets' spread between them is the light's
        signal plus the noise, and the residuals' spread between them is the noise (and what the
        model misses of the light). Returns {"snr": signal rms / noise rms, "signal_rms",
        "noise_rms"} per pixel, image and channel, pooled over the views of two images or more,
        or None without any. One view of 8 lights, material stated (README): 10.6 under hall.exr
        erred 0.45, 41.6 on the same at 2048 spp 0.10, 217 under the sunsky 0.035 (with the
        height prior 0.41, 0.099, 0.035)."""
        signal = noise = 0.0
        images_dof = noise_dof = 0
        for view, images in zip(self.views, self._evaluated_images(values, shape, material, env_scale)):
            K = len(view.images)
            if images is None or K < 2:
                continue
            t = _stacked(view.targets)
            r = _stacked(images) - t
            total = float(((t - t.mean(0)) ** 2).sum())           # signal + (K - 1) noise variances
            left = float(((r - r.mean(0)) ** 2).sum())            # (K - 1) noise variances
            signal += max(total - left, 0.0)
            noise += left
            images_dof += t.size
            noise_dof += t.size // K * (K - 1)
        if not noise_dof:
            return None
        signal_rms, noise_rms = np.sqrt(signal / images_dof), np.sqrt(noise / noise_dof)
        # (no residual spread at all, a model exactly right on noise-free targets: no ratio to give)
        return {"snr": float(signal_rms / noise_rms) if noise_rms > 0 else None,
                "signal_rms": float(signal_rms), "noise_rms": float(noise_rms)}

    def noise_weights(self):
        """Per view, the loss weights reweighing set (numpy, one per lane and image), or None
        where it set none: what a checkpoint keeps, so that a resumed fit goes on with the
        weights the interrupted one had (estimated again, they would differ)."""
        return [[np.array(w, dtype=np.float32) for w in v.weights] if v.prior_weights is not None and
                v.weights is not None else None for v in self.views]

    def restore_noise_weights(self, saved):
        """Set the weights ``noise_weights`` returned (a checkpoint's)."""
        for view, ws in zip(self.views, saved):
            if ws is not None:
                view.weights = [aligned_float(self.T, w) for w in ws]
                dr.make_opaque(view.weights)

    def _set_noise_weights(self, view, per_image):
        """The view's loss weights: each image's weights before reweighing times its noise weights
        (one per lane), opaque so that the frozen loss reads them as inputs."""
        view.weights = [aligned_float(self.T, prior * w) for prior, w in zip(view.prior_weights, per_image)]
        dr.make_opaque(view.weights)

    def loss(self, values, shape, material=None, env_scale=None):
        """The image loss over every view plus the priors (smoothness, cfg.height_prior's). With a
        constant albedo to recover (cfg.fit_albedo == "constant"), it is eliminated in closed form
        each evaluation (variable projection): joint descent on it and the height was slow, the
        albedo's error bending the normals for hundreds of iterations (measured: README)."""
        cfg = self.cfg
        inv_values, huber_knee = self.loss_constants
        data = 0.0
        for view, images in zip(self.views, self.model_images(values, shape, material, env_scale)):
            if images is None:
                continue
            per_lane = 0.0
            for k, r in enumerate(self.residuals(images, view.targets)):
                if view.weights is not None:
                    # a weight is an inverse noise variance: the residual in units of its noise's
                    # standard deviation, so that Huber's knee and L1's slope scale with it too
                    # (for L2 the same as weighing the squared residual)
                    r = r * dr.sqrt(view.weights[k])
                term = 0.0
                for c in range(3):
                    term = term + _residual_loss(r[c], cfg.loss, huber_knee)
                per_lane = per_lane + term
            data = data + dr.sum(per_lane)
        if isinstance(data, float):        # no lane at all: still a Dr.Jit value of the unknowns
            data = 0.0 * dr.mean(values)
        data = data * inv_values
        if cfg.smoothness or cfg.height_prior:
            du, dv = self.height_field(values, shape).derivative_buffers("backward")
            slopes = dr.mean(du * du + dv * dv)
            data += cfg.smoothness * slopes
        if cfg.height_prior:
            a, b = self.height_prior_weights
            data += a * dr.mean(values * values) + b * slopes
        return data

    def to_numpy(self, image):
        return to_numpy(image, self.views[0].scene.camera)
