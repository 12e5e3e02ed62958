"""The Mitsuba backend: bumpfit's normal models inside a Mitsuba BSDF plugin, and conversion of
a :class:`Scene` into a Mitsuba scene, so that the same scene renders with Mitsuba's integrators
(cast shadows, environment illumination) or with the built-in ``bumpmap`` as a baseline.

The plugin ``bumpfit`` computes the same perturbed normal as the shader from Mitsuba's
SurfaceInteraction (p, n, dp_du, dp_dv, uv; n_u = dp_du / r on a sphere, 0 on a flat surface:
Mitsuba reports dn_du = 0 for spheres, so the exact model needs it from the radius). Its
reflectance is the shader's Lambert + Blinn-Phong, plus a delta mirror lobe of weight ``kr``.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from .._base.errors import BumpfitError

PLUGIN = "bumpfit"
_registered = []


def _plugin_class():
    import mitsuba as mi
    from .._scene.height import HeightField, procedural_height
    from .._scene.normals import perturbed_normal
    from .brdf import brdf_cos
    from .._scene.environment import reflect
    from .._base.backend import array_namespace

    class BumpfitBSDF(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.T = array_namespace()
            self.model = props.get("normal_model", "tangent")
            self.scheme = props.get("scheme", "bilinear")
            self.scale = props.get("scale", 1.0)
            self.radius = props.get("radius", 0.0)               # 0: flat surface
            self.orientation = props.get("orientation", -1.0 if self.radius > 0 else 1.0)
            self.wrap_u = self.radius > 0
            albedo = props.get("albedo", mi.ScalarColor3f(0.8))
            self.albedo = mi.Color3f(albedo)
            self.ks = props.get("ks", 0.0)
            self.shininess = props.get("shininess", 32.0)
            self.kr = props.get("kr", 0.0)
            self.ior = props.get("ior", 0.0) or None        # 0: no coat (Lambert)
            self.lobe = "ggx" if props.get("ggx", False) else "phong"
            self.shape = None
            self.height = None
            if "height" in props:          # a nested bitmap texture
                data = np.array(mi.traverse(props.get("height"))["data"])
                self._set_height(data[..., 0])
            elif "procedural" in props:    # e.g. "orange(seed=0)": made by code
                self._set_height(procedural_height(props.get("procedural")))
            smooth = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            if self.ks > 0:
                smooth |= mi.BSDFFlags.GlossyReflection
            self.m_components = [smooth] + ([mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.FrontSide] if self.kr > 0 else [])
            self.m_flags = smooth | (self.m_components[1] if self.kr > 0 else 0)

        def _set_height(self, array):
            self.shape = array.shape
            self.height = mi.Float(np.ascontiguousarray(array, dtype=np.float32).ravel())

        def _normal(self, si):
            """World-space perturbed normal and the reference (unbumped) normal."""
            if self.height is None:          # nested in Mitsuba's bumpmap: use its frame
                return si.sh_frame.n, si.sh_frame.n
            from .._scene.geometry import SurfacePoint
            zero = dr.zeros(mi.Vector3f, dr.width(si.p))
            r = self.radius
            sp = SurfacePoint(p=si.p, p_u=si.dp_du, p_v=si.dp_dv, n=si.n,
                              n_u=si.dp_du / r if r > 0 else zero, n_v=si.dp_dv / r if r > 0 else zero,
                              uv=si.uv)
            hf = HeightField.from_values(self.height, self.shape, self.scale, self.wrap_u, T=self.T)
            d, d_u, d_v = hf.eval(mi.Point2f(si.uv), self.scheme)
            normal, _ = perturbed_normal(self.model, sp, d, d_u, d_v, self.orientation)
            return normal, si.n

        def _smooth(self, si, wo_world, active):
            normal, ref = self._normal(si)
            wi_world = si.to_world(si.wi)
            ok = active & (dr.dot(ref, wo_world) > 0) & (dr.dot(ref, wi_world) > 0)
            value = brdf_cos(normal, wo_world, wi_world, self.albedo, self.ks, self.shininess, self.ior, self.lobe)
            return dr.select(ok, value, 0.0), normal

        def _delta_prob(self):
            return self.kr / (1.0 + self.kr) if self.kr > 0 else 0.0

        def eval(self, ctx, si, wo, active=True):
            value, _ = self._smooth(si, si.to_world(wo), active)
            return value

        def pdf(self, ctx, si, wo, active=True):
            q = self._delta_prob()
            return (1 - q) * dr.select(active, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            q = self._delta_prob()
            bs = mi.BSDFSample3f()
            cos_wo = mi.warp.square_to_cosine_hemisphere(sample2)
            choose_delta = active & (sample1 < q)
            normal, ref = self._normal(si)
            wi_world = si.to_world(si.wi)
            mirror = reflect(-wi_world, normal)
            wo_world = dr.select(choose_delta, mirror, si.to_world(cos_wo))
            bs.wo = si.to_local(wo_world)
            bs.eta = 1.0
            bs.sampled_component = dr.select(choose_delta, 1, 0)
            bs.sampled_type = dr.select(choose_delta, mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            smooth_pdf = (1 - q) * mi.warp.square_to_cosine_hemisphere_pdf(cos_wo)
            bs.pdf = dr.select(choose_delta, q, smooth_pdf)
            smooth_value, _ = self._smooth(si, wo_world, active & ~choose_delta)
            above = (dr.dot(ref, mirror) > 0) & (dr.dot(ref, wi_world) > 0)
            weight = dr.select(choose_delta, dr.select(above, self.kr / max(q, 1e-12), 0.0),
                               smooth_value / dr.maximum(smooth_pdf, 1e-12))
            ok = active & (bs.pdf > 0)
            return bs, dr.select(ok, weight, 0.0)

        def traverse(self, callback):
            if self.height is not None:
                callback.put("height", self.height, mi.ParamFlags.Differentiable)
            callback.put("albedo", self.albedo, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys=None):
            pass

        def to_string(self):
            return f"BumpfitBSDF[model={self.model}, scheme={self.scheme}, scale={self.scale}]"

    return BumpfitBSDF


def register() -> None:
    """Register the ``bumpfit`` BSDF with Mitsuba (once per process, after the variant is set)."""
    import mitsuba as mi
    if mi.variant() in _registered:
        return
    mi.register_bsdf(PLUGIN, lambda props: _plugin_class()(props))
    _registered.append(mi.variant())


def _bitmap(array: np.ndarray):
    import mitsuba as mi
    a = np.ascontiguousarray(np.asarray(array, dtype=np.float32))
    return mi.Bitmap(a[..., None] if a.ndim == 2 else a)


def bsdf_dict(scene, normal_model: str = "tangent", scheme: str = "bilinear") -> dict:
    """The Mitsuba BSDF for a scene's material and bump."""
    from .._scene.height import HeightField
    from .._scene.geometry import Sphere
    m = scene.material
    albedo = np.asarray(m.albedo, float)
    if albedo.shape != (3,):
        raise BumpfitError("the Mitsuba backend supports a constant albedo only")
    surface = scene.surface
    radius = surface.radius if isinstance(surface, Sphere) else 0.0
    base = {"type": PLUGIN, "albedo": {"type": "rgb", "value": albedo.tolist()}, "ks": float(m.ks),
            "shininess": float(m.shininess), "kr": float(m.kr), "ior": float(m.ior or 0.0), "ggx": m.lobe == "ggx", "radius": float(radius),
            "orientation": float(surface.orientation), "normal_model": normal_model, "scheme": scheme}
    h = scene.height
    if getattr(scene, "target_bsdf", None) is not None:
        return _mitsuba_material(scene.target_bsdf, albedo, h)
    if h is None:
        return base
    if not isinstance(h, HeightField):
        raise BumpfitError("the Mitsuba backend needs a sampled height field (analytic bumps are shader-only)")
    tex = {"type": "bitmap", "bitmap": _bitmap(h.numpy()), "raw": True, "filter_type": "bilinear"}
    if normal_model == "mitsuba":
        # Mitsuba's own bumpmap (Blinn's model on its bilinear texture, repeat wrap in u and v)
        nested = dict(base)
        return {"type": "bumpmap", "scale": h.scale, "texture": tex, "bsdf": nested}
    return dict(base, height=tex, scale=h.scale)


def _mitsuba_material(spec, albedo, height):
    """One of Mitsuba's own BSDFs (see MitsubaMaterial) over its built-in bumpmap of the height,
    with the shadow-terminator softening and the normal flipping off, so that the bump is the
    textbook tangent-plane one (measured: they differ by 5e-8 with these off)."""
    from .._scene.height import HeightField
    reflectance = {"type": "rgb", "value": [float(a) for a in albedo]}
    if spec.type == "diffuse":
        inner = {"type": "diffuse", "reflectance": reflectance}
    else:
        inner = {"type": "roughplastic", "distribution": "ggx", "alpha": float(spec.alpha),
                 "int_ior": float(spec.int_ior), "ext_ior": 1.0, "diffuse_reflectance": reflectance}
    if height is None:
        return inner
    if not isinstance(height, HeightField):
        raise BumpfitError("Mitsuba's bumpmap needs a sampled height field")
    tex = {"type": "bitmap", "bitmap": _bitmap(height.numpy()), "raw": True, "filter_type": "bilinear"}
    return {"type": "bumpmap", "scale": float(height.scale), "texture": tex, "bsdf": inner,
            "use_shadowing_function": False, "flip_invalid_normals": False}


def _require_sampler(sampler: str) -> None:
    from .._scene.scene import MITSUBA_SAMPLERS
    if sampler not in MITSUBA_SAMPLERS:
        raise BumpfitError(f"unknown Mitsuba sampler {sampler!r}; choose from {', '.join(MITSUBA_SAMPLERS)}")


def sample_count(sampler: str, spp: int) -> int:
    """The samples per pixel Mitsuba's ``sampler`` takes for ``spp``: stratified samplers round
    up to their grids (multijitter 32 -> 35, 128 -> 132; ldsampler to powers of 4; orthogonal to
    squares of primes). Asked of Mitsuba itself, its warning held back: callers render with the
    returned count and report it."""
    import mitsuba as mi
    _require_sampler(sampler)
    if sampler == "independent":
        return int(spp)
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)
    try:
        return int(mi.load_dict({"type": sampler, "sample_count": int(spp)}).sample_count())
    finally:
        mi.set_log_level(level)


def scene_dict(scene, normal_model="tangent", scheme="bilinear", integrator="direct", max_depth=3,
               sampler="independent") -> dict:
    """A Mitsuba scene dict for ``scene`` (perspective camera, box pixel filter)."""
    import mitsuba as mi
    from .._scene.environment import CubeMapEnvironment, LatLongEnvironment
    from .._scene.scene import DirectionalLight, PointLight
    _require_sampler(sampler)
    register()
    cam = scene.camera
    if cam.orthographic:
        raise BumpfitError("the Mitsuba backend renders perspective cameras only")
    d = {"type": "scene",
         "integrator": {"type": integrator} if integrator == "direct" else {"type": integrator, "max_depth": max_depth},
         "sensor": {"type": "perspective", "fov": cam.fov, "fov_axis": "x",
                    "to_world": mi.ScalarTransform4f().look_at(origin=list(map(float, cam.origin)),
                                                               target=list(map(float, cam.target)),
                                                               up=list(map(float, cam.up))),
                    "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                             "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                    "sampler": {"type": sampler}},
         "surface": dict(scene.surface.mitsuba_dict(), bsdf=bsdf_dict(scene, normal_model, scheme))}
    for k, light in enumerate(scene.lights):
        if isinstance(light, PointLight):
            d[f"light{k}"] = {"type": "point", "position": list(map(float, light.position)),
                              "intensity": {"type": "rgb", "value": list(map(float, light.intensity))}}
        elif isinstance(light, DirectionalLight):
            d[f"light{k}"] = {"type": "directional", "direction": [-float(c) for c in light.direction],
                              "irradiance": {"type": "rgb", "value": list(map(float, light.irradiance))}}
    env = scene.environment
    if isinstance(env, CubeMapEnvironment):
        env = env.to_latlong()
    if isinstance(env, LatLongEnvironment):
        scale = env.scale
        if isinstance(scale, dr.ArrayBase):
            scale = float(np.array(scale).ravel()[0])
        d["environment"] = {"type": "envmap", "bitmap": _bitmap(env.array), "scale": float(scale),
                            "to_world": mi.ScalarTransform4f(env.to_world_matrix().tolist())}
    return d


def render_mitsuba(scene, normal_model="tangent", scheme="bilinear", spp=64, seed=0,
                   integrator="direct", lights=None, sampler="independent"):
    """Render one image per light with Mitsuba (``sampler``: one of MITSUBA_SAMPLERS); returns
    (H, W, 3) numpy arrays."""
    import mitsuba as mi
    from dataclasses import replace
    lights = scene.lights if lights is None else lights
    spp = sample_count(sampler, spp)
    images = []
    for light in lights or [None]:
        single = replace(scene, lights=[light] if light is not None else [])
        ms = mi.load_dict(scene_dict(single, normal_model, scheme, integrator, sampler=sampler))
        img = mi.render(ms, spp=spp, seed=seed)
        images.append(np.array(img, dtype=np.float32)[..., :3])
    return images
