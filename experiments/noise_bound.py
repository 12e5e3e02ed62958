"""How well could any fit do on these targets? The noise's bound on the height error, and where a
linearised fit lands.

A fit reads the height D from images with noise. Linearised at the true height D0 the images are
I(D) ~ I(D0) + J (D - D0), J the shader's Jacobian in the texels; with Gaussian noise of
covariance Sigma per pixel the Fisher information is F = J^T Sigma^-1 J, and no unbiased
estimator's error covariance is below F^-1 (the Cramer-Rao bound; a ridge of 1e-8 x F's mean
diagonal keeps the unobserved texels invertible: they are marginalised, not scored). A prior
trades that variance for a bias, so the bound does not hold a fit with one; instead the script
solves the linearised fit itself from the truth,

    D = D0 + (F + P)^-1 (J^T Sigma^-1 r - P D0),

P the fit's height prior (bumpfit fit's a I + b L, its weights set from the true height's
spreads as the fit sets them from its own, times a factor: 0.5 is the fit's), on residuals r of
(1) the renders' own noise alone (with --noise-from: the difference of two renders of the same
targets / sqrt 2; else Gaussian noise of covariance Sigma), no model error in it: what the noise
costs such a fit; (2) the targets themselves, r = targets - model(D0): the noise and the model's
error. Each error is scored as the fit scores its own: over the observed texels (the polar
caps apart), the mean offset removed, relative to the true height's spread; the bound as
sqrt((tr C_oo - 1^T C_oo 1 / n) / n) / std(D0) for C = F^-1.

Three data models: every image as it is ("all images": the room's shading as information,
exact); each image less (1 - w) x its view's mean, w the fit's shared weight (--fit's, else the
default's); and only what the moving light changes ("moving light", w = 0). With
--with-material the linear fits (on the noise and on the targets) also solve for the material's
unknowns (albedo, ks, shininess, index, room scale, falloff knots) beside the height, as bumpfit
fit does, and the bound is given with them unknown too: the height block of the joint
information matrix's inverse (what an unknown material costs the height, on top of the noise).

J comes from forward-mode AD of the fit's own shading (ShaderProblem.model_images): texels are
coloured by (row mod 4, column mod 4; mod 8 with sub-samples), no pixel's stencil holds two
texels of one colour, so each of 16 (64) passes gives every pixel's derivative in one texel; J
is checked against a forward-mode derivative in a random direction. Sigma per pixel: each
pixel's 3 x 3 channel covariance (one path carries all three channels), from the two renders'
difference (--noise-from) or from the residuals' spread between a view's images about their
mean at the true height, either averaged over the fit's noise window. --gauss-newton N also
relinearises N times on the targets, from the truth and from --fit's height: whether the
linearisation holds, and whether the fit found its loss's minimum.

The material: the manifest's where it states one, else the one a fit recovered (--fit DIR: its
metrics.json), held fixed: the bound is for a model whose material is known.

    .venv/bin/python experiments/noise_bound.py TARGETS [--fit FITDIR] [--noise-from TARGETS2]
        [--with-material] [--supersample S] [--gauss-newton N] [--out FILE.json]

15-20 s a case here (one view, 8 lights, 256^2, 128 x 256 texels); 4 min at --supersample 4.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

COLOURS = 4          # the stencils span 4 texels (bicubic; bilinear and the FD schemes fewer)
RIDGE = 1e-8         # x the mean diagonal of F over the observed texels: keeps F + ridge invertible


def fail(message):
    print(f"noise_bound: {message}", file=sys.stderr)
    sys.exit(2)


def fit_metrics_of(fit_dir):
    """A fit's metrics.json (bumpfit fit --out DIR), or a one-line error."""
    path = Path(fit_dir) / "metrics.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        fail(f"cannot read {path}: {e}")


def fitted_material(fit_dir):
    """The Material and room scale a fit recovered (its metrics.json)."""
    from bumpfit._scene.scene import Material
    m = fit_metrics_of(fit_dir)
    if "fitted_albedo" not in m:
        fail(f"{fit_dir}/metrics.json has no fitted material (a fit with the material stated?)")
    material = Material(albedo=tuple(float(a) for a in m["fitted_albedo"]), ks=float(m.get("fitted_ks", 0.0)),
                        shininess=float(m.get("fitted_shininess", 32.0)), ior=m.get("fitted_ior"),
                        lobe=m.get("fitted_lobe", "phong"), falloff=m.get("fitted_falloff"))
    return material, m.get("fitted_env_scale")


def problem_of(targets, fit_dir, supersample=None):
    """The ShaderProblem `bumpfit fit --targets` would build, with the material known."""
    from bumpfit._base.backend import array_namespace
    from bumpfit._cli_fit import config_from_args
    from bumpfit._fit.shader_problem import ShaderProblem
    from bumpfit.cli import build_parser
    T = array_namespace()
    scene = targets.scene
    if not targets.material_known:
        if fit_dir is None:
            fail("the targets do not state their material: pass --fit DIR (a fit of them) for the recovered one")
        material, env_scale = fitted_material(fit_dir)
        scene = replace(scene, material=material)
        if env_scale is not None and scene.environment is not None:
            scene = replace(scene, environment=scene.environment.with_frame(scale=float(env_scale)))
    args = build_parser().parse_args(["fit", "--targets", str(targets.folder), "--out", "unused"])
    cfg = config_from_args(args, targets.height_shape, targets.normal_model, targets.scheme, material_known=True,
                           environment=scene.environment is not None, mirror=scene.material.kr > 0)
    if supersample:
        cfg = replace(cfg, supersample=supersample)
    problem = ShaderProblem(scene, targets.lights, targets.images, targets.height_scale, cfg, T,
                            cameras=targets.cameras, env_rotations=targets.env_rotations)
    return problem, cfg, T


def stencil_texels(uv, shape, colour, block, colours):
    """Per pixel (``block`` consecutive lanes of sub-samples each), the flat index of the texel of
    ``colour`` (row mod colours, column mod colours) in the pixel's stencil: the rows i0 - 1 ..
    i0 + 2 about each sub-sample's bilinear base texel, over its sub-samples (columns alike, u
    wrapping). Right while a pixel's stencil spans fewer than ``colours`` texels each way (the
    directional check in main says whether it did)."""
    H, W = shape
    ci, cj = colour
    i0 = np.floor(uv[1] * H - 0.5).astype(np.int64).reshape(-1, block)
    j0 = np.floor(uv[0] * W - 0.5).astype(np.int64).reshape(-1, block)
    # the columns about the pixel's first sub-sample, so that a pixel on the seam does not span the map
    dj = (j0 - j0[:, :1] + W // 2) % W - W // 2
    i_lo = i0.min(1) - 1
    j_lo = j0[:, 0] + dj.min(1) - 1
    i = np.clip(i_lo + (ci - i_lo) % colours, 0, H - 1)
    j = (j_lo + (cj - j_lo) % colours) % W
    return i * W + j


def forward_derivatives(per_view):
    """Per view, its images' forward-mode derivatives (numpy, K x pixels x 3; None where None),
    once the unknowns' gradients are seeded."""
    import drjit as dr
    out = []
    for images in per_view:
        if images is None:
            out.append(None)
            continue
        dr.forward_to(images)
        out.append(np.stack([np.stack([np.array(dr.grad(img[c]), np.float64) for c in range(3)], -1)
                             for img in images]))
    return out


def directional(problem, values, shape, direction, T):
    """Per view, the images' forward-mode derivative along ``direction`` (numpy, K x pixels x 3)."""
    import drjit as dr
    x = T.Float(values)
    dr.enable_grad(x)
    dr.set_grad(x, T.Float(direction))
    return forward_derivatives(problem.model_images(x, shape))


def jacobian(problem, values, shape, T):
    """Per view (pixels > 0): (columns pixels x C, derivatives K x pixels x 3 x C), C colours."""
    H, W = shape
    rows, cols = np.divmod(np.arange(H * W), W)
    n_colours = COLOURS if problem.cfg.supersample == 1 else 2 * COLOURS    # a pixel's sub-samples span more
    colours = [(a, b) for a in range(n_colours) for b in range(n_colours)]
    per_view = [None if not v.samples.surface_pixels else ([], []) for v in problem.views]
    for colour in colours:
        seed = ((rows % n_colours == colour[0]) & (cols % n_colours == colour[1])).astype(np.float64)
        grads = directional(problem, values, shape, seed, T)
        for v, (view, g) in enumerate(zip(problem.views, grads)):
            if g is None:
                continue
            uv = view.samples.hits.sp.uv
            per_view[v][0].append(stencil_texels((np.array(uv.x, np.float64), np.array(uv.y, np.float64)),
                                                 shape, colour, view.samples.block, n_colours))
            per_view[v][1].append(g)
    return [None if pv is None else (np.stack(pv[0], -1), np.stack(pv[1], -1)) for pv in per_view]


def noise_covariance(problem, residuals, twin=None):
    """Per view, each lane's noise covariance (lanes x 3 x 3), window-averaged: the spread of
    ``residuals`` (per view, the targets less the model at the true height, K x lanes x 3)
    between the view's images about their mean, or with ``twin`` (a problem on a second render
    of the same targets, another seed) half the square of the two renders' difference, pooled
    over the images."""
    from bumpfit._fit.shader_problem import _stacked, _window_mean
    out = []
    for v, (view, r) in enumerate(zip(problem.views, residuals)):
        K = len(view.images)
        if r is None or K < 2:
            out.append(None)
            continue
        if twin is None:
            r = r - r.mean(0)
            cov = np.einsum("kla,klb->lab", r, r) / (K - 1)
        else:
            r = _stacked(view.targets) - _stacked(twin.views[v].targets)
            cov = np.einsum("kla,klb->lab", r, r) / (2 * K)
        cov = np.stack([np.stack([_window_mean(cov[:, a, b], view.samples.pixels, view.scene.camera)
                                  for b in range(3)], -1) for a in range(3)], -2)
        # floor: a pixel whose images agree exactly must not count as noise-free
        floor = 1e-6 * float(np.mean(np.trace(cov, axis1=1, axis2=2)) / 3)
        out.append(cov + floor * np.eye(3))
    return out


def fisher(jac, covs, n_texels):
    """(F over every image, F of the view means x K): F_moving = F_all - F_mean."""
    from scipy import sparse
    F_all = F_mean = sparse.csr_matrix((n_texels, n_texels))
    for jv, cov in zip(jac, covs):
        if jv is None or cov is None:
            continue
        cols, G = jv                                     # pixels x C, K x pixels x 3 x C
        K, n = G.shape[0], G.shape[1]
        L = np.linalg.cholesky(np.linalg.inv(cov))       # Sigma^-1 = L L^T: whitened rows L^T J
        Gw = np.einsum("lca,klcs->klas", L, G)
        def gram(vals, k_count):
            row = np.arange(k_count * n * 3).reshape(k_count, n, 3)
            M = sparse.csr_matrix((vals.ravel(), (np.repeat(row[..., None], cols.shape[1], -1).ravel(),
                                                  np.broadcast_to(cols[None, :, None, :], vals.shape).ravel())),
                                  shape=(k_count * n * 3, n_texels))
            return (M.T @ M).tocsr()
        F_all = F_all + gram(Gw, K)
        F_mean = F_mean + K * gram(Gw.mean(0, keepdims=True), 1)
    return F_all, F_mean


def gauss_newton_step(problem, values, shape, covs, P, shared_off, T):
    """One Gauss-Newton step of the linearised MAP fit at ``values``: the minimiser of
    1/2 |L^T (r - J dx)|^2 + 1/2 (values + dx)^T P (values + dx), r the targets minus the model,
    each image's residual less ``shared_off`` x its view's mean. Returns values + dx."""
    import drjit as dr
    from scipy.sparse.linalg import splu
    from bumpfit._fit.shader_problem import _stacked
    jac = jacobian(problem, values, shape, T)
    F_all, F_mean = fisher(jac, covs, values.size)
    F = F_all - shared_off * F_mean
    with dr.suspend_grad():
        per_view = problem.model_images(T.Float(values), shape)
    residuals = [None if im is None else _stacked(v.targets) - _stacked(im) for v, im in zip(problem.views, per_view)]
    g = residual_gradient(jac, covs, residuals, shared_off, values.size)
    return values + splu((F + P).tocsc()).solve(g - P @ values)


def scored_rmse(values, truth, observed, spread):
    d = (values - truth).reshape(observed.shape)
    d = d - d[observed].mean()
    return float(np.sqrt(np.mean(d[observed] ** 2)) / spread)


def difference_operators(shape, wrap_u):
    """Sparse backward differences in u and v (the fit's smoothness and height prior's)."""
    from scipy import sparse
    H, W = shape
    idx = np.arange(H * W).reshape(H, W)
    left = np.roll(idx, 1, 1) if wrap_u else np.concatenate([idx[:, :1], idx[:, :-1]], 1)
    up = np.concatenate([idx[:1], idx[:-1]], 0)
    eye = sparse.identity(H * W, format="csr")
    def shift(to):
        return sparse.csr_matrix((np.ones(H * W), (idx.ravel(), to.ravel())), shape=(H * W, H * W))
    return eye - shift(left), eye - shift(up)


def scored_error(A, observed, spread, material=None):
    """sqrt((tr C_oo - 1^T C_oo 1 / n) / n) / spread for C = A^-1: the observed texels' block
    from the Schur complement of the unobserved ones (sparse solves for the observed texels
    they touch). ``material``: (B, M), the material's blocks of the joint information matrix
    [[A, B], [B^T, M]]; C is then its height block, A^-1 + U K U^T with U = A^-1 B and
    K = (M - B^T U)^-1 (the bound with the material unknown too)."""
    from scipy import linalg
    from scipy.sparse.linalg import splu
    o = np.flatnonzero(observed.ravel())
    u = np.flatnonzero(~observed.ravel())
    A = A.tocsr()
    A_oo = A[o][:, o].toarray()
    A_uo = A[u][:, o].tocsc()
    touched = np.flatnonzero(np.diff(A_uo.indptr))
    S = A_oo
    if touched.size:
        lu = splu(A[u][:, u].tocsc())
        B = A_uo[:, touched].toarray()
        X = lu.solve(B)
        S = S.copy()
        S[np.ix_(touched, touched)] -= B.T @ X
    c, low = linalg.cho_factor(S, lower=True)
    C = linalg.cho_solve((c, low), np.eye(len(o)))
    if material is not None:
        B, M = material
        U = splu(A.tocsc()).solve(B)
        K = np.linalg.inv(M - B.T @ U + 1e-12 * np.trace(M) * np.eye(len(M)))
        C = C + U[o] @ K @ U[o].T
    n = len(o)
    mse = (np.trace(C) - C.sum() / n) / n
    return float(np.sqrt(max(mse, 0.0)) / spread)


PRIOR_FACTORS = (0.1, 0.5, 2.0, 8.0)   # the fit's height prior times these (0.5 is the fit's own)


class MaterialColumns:
    """The material as unknowns of the linear fit too: its albedo (3) and the unknowns bumpfit
    fit recovers beside it (MaterialParam's: ks, log shininess, log(ior - 1), log room scale, the
    falloff's log knots), about the problem's material."""

    def __init__(self, problem, T):
        from bumpfit._fit.params import MaterialParam
        base = problem.views[0].scene.material
        env = problem.views[0].scene.environment
        falloff = base.falloff is not None and not isinstance(base.falloff, str)
        cfg = replace(problem.cfg, fit_albedo="none", fit_specular=True, fit_ior=base.ior is not None,
                      fit_env_scale=env is not None, fit_falloff=falloff, lobe=base.lobe)
        scale = float(np.asarray(env.scale).ravel()[0]) if env is not None else 1.0
        self.problem, self.T, self.base = problem, T, base
        self.param = MaterialParam(base, cfg, problem.cfg.schedule[-1], problem.wrap_u, T, env_scale=scale)
        # the problem's material in the parametrisation's own coordinates (MaterialParam.material inverted)
        m0 = np.zeros(self.param.size)
        slots = self.param.slots
        m0[slots["specular"]:slots["specular"] + 2] = (float(base.ks), np.log(float(base.shininess)))
        if "ior" in slots:
            m0[slots["ior"]] = np.log(float(base.ior) - 1.0)
        if "env_scale" in slots:
            m0[slots["env_scale"]] = np.log(scale)
        if "falloff" in slots:
            m0[slots["falloff"]:slots["falloff"] + len(base.falloff) - 1] = np.log(np.asarray(base.falloff[:-1], float))
        self.x0 = np.concatenate([np.broadcast_to(np.asarray(base.albedo, float), 3), m0])

    def material(self, x):
        """(Material, room scale) as Dr.Jit expressions of the unknowns ``x`` (albedo, then m)."""
        import drjit as dr
        T = self.T
        albedo = T.Array3(*(dr.gather(T.Float, x, k) for k in range(3)))
        m = dr.gather(T.Float, x, dr.arange(T.UInt, self.param.size) + 3)
        return replace(self.param.material(m), albedo=albedo), self.param.env_scale(m)

    def jacobian(self, values, shape):
        """Per view, the images' derivatives in each unknown (K x pixels x 3 x unknowns)."""
        import drjit as dr
        T = self.T
        cols = []
        for q in range(len(self.x0)):
            x = T.Float(self.x0)
            dr.enable_grad(x)
            seed = np.zeros(len(self.x0))
            seed[q] = 1.0
            dr.set_grad(x, T.Float(seed))
            material, scale = self.material(x)
            cols.append(forward_derivatives(self.problem.model_images(T.Float(values), shape, material, scale)))
        return [None if cols[0][v] is None else np.stack([c[v] for c in cols], -1) for v in range(len(cols[0]))]


def material_blocks(jac, covs, material_jac, residuals, shared_off, n):
    """The material's blocks of the joint normal equations (no prior on it): B = F_hm (texels x
    unknowns), M = F_mm, and b_m = J_m^T Sigma^-1 r (zeros without ``residuals``)."""
    Q = material_jac[next(v for v, j in enumerate(material_jac) if j is not None)].shape[-1]
    B = np.zeros((n, Q))
    M = np.zeros((Q, Q))
    b_m = np.zeros(Q)
    for v, (Jm, cov) in enumerate(zip(material_jac, covs)):
        if Jm is None or cov is None:
            continue
        # one side less shared_off x the mean: the same quadratic form as both sides less
        # (1 - w) x their means (see main)
        inv = np.linalg.inv(cov)
        WJm = np.einsum("lab,klbq->klaq", inv, Jm)
        M += np.einsum("klaq,klap->qp", Jm, WJm - shared_off * WJm.mean(0, keepdims=True))
        if residuals is not None:
            r = residuals[v]
            b_m += np.einsum("klaq,kla->q", WJm, r - shared_off * r.mean(0))
        Jm = Jm - shared_off * Jm.mean(0, keepdims=True)
        for q in range(Q):
            one = [None] * len(material_jac)
            one[v] = Jm[..., q]
            B[:, q] += residual_gradient(jac, covs, one, 0.0, n)
    return B, M, b_m


def joint_solve(A, b_d, jac, covs, material_jac, residuals, shared_off):
    """The linear fit with the material's unknowns beside the height's: A = F + P over the
    texels, b_d its right-hand side; the material's block from its columns (no prior on it).
    Returns the height's step (the material's is eliminated by its Schur complement)."""
    from scipy.sparse.linalg import splu
    B, M, b_m = material_blocks(jac, covs, material_jac, residuals, shared_off, A.shape[0])
    lu = splu(A.tocsc())
    X = lu.solve(B)
    y = lu.solve(b_d)
    dm = np.linalg.solve(M - B.T @ X + 1e-12 * np.trace(M) * np.eye(len(M)), b_m - B.T @ y)
    return y - X @ dm


def residual_gradient(jac, covs, residuals, shared_off, n_texels):
    """J^T Sigma^-1 r over the views (residuals per view, K x pixels x 3), each image's residual
    less ``shared_off`` times its view's mean (1 - w^2 for a shared weight w: see main)."""
    g = np.zeros(n_texels)
    for jv, cov, r in zip(jac, covs, residuals):
        if jv is None or cov is None or r is None:
            continue
        cols, G = jv
        if shared_off:
            r = r - shared_off * r.mean(0)
        wr = np.einsum("lab,klb->kla", np.linalg.inv(cov), r)
        np.add.at(g, cols, np.einsum("klcs,klc->ls", G, wr))
    return g


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("targets", help="a targets folder with its true height (bumpfit render ... --out DIR)")
    p.add_argument("--fit", help="a fit of these targets (bumpfit fit --out DIR): its recovered material, its height")
    p.add_argument("--noise-from", metavar="DIR",
                   help="a second render of the same targets with another seed: the noise from the two "
                        "renders' difference")
    p.add_argument("--supersample", type=int, default=None, metavar="S",
                   help="the model's S x S sub-samples a pixel (default: the fit's)")
    p.add_argument("--gauss-newton", type=int, default=0, metavar="N",
                   help="relinearise the fit on the targets N times (the fit's prior, the moving light's "
                        "data) from the truth and from --fit's height")
    p.add_argument("--with-material", action="store_true",
                   help="the linear fit on the targets solves for the material's unknowns too (albedo, lobe, "
                        "index, room scale, falloff), as bumpfit fit does")
    p.add_argument("--out", help="write the numbers as JSON here too")
    args = p.parse_args(argv)
    from scipy import sparse
    from scipy.sparse.linalg import splu
    from bumpfit._base.backend import init
    from bumpfit._base.errors import BumpfitError
    from bumpfit._fit.metrics import polar_caps
    from bumpfit._fit.params import resample
    from bumpfit._fit.shader_problem import _stacked
    from bumpfit._fit.targets import load_targets
    init("cpu", None)
    try:
        targets = load_targets(args.targets)
        second = load_targets(args.noise_from) if args.noise_from else None
    except BumpfitError as e:
        fail(str(e))
    if targets.true_height is None:
        fail(f"{args.targets} has no true height: nothing to bound")
    if second is not None and (len(second.images) != len(targets.images) or repr(second.lights) != repr(targets.lights)
                               or second.images[0].shape != targets.images[0].shape):
        fail(f"{args.noise_from} is not a second render of {args.targets} (other images)")
    t0 = time.perf_counter()
    problem, cfg, T = problem_of(targets, args.fit, args.supersample)
    twin = problem_of(second, args.fit, args.supersample)[0] if second is not None else None
    shape = tuple(cfg.schedule[-1])
    wrap_u = targets.scene.surface.wrap_u
    truth = np.asarray(targets.true_height, np.float64) / targets.height_scale
    if truth.shape != shape:
        truth = resample(truth, shape, wrap_u, T)
    observed, _ = problem.observation(shape, cfg.observe)
    if wrap_u:
        observed &= ~polar_caps(shape, cfg.polar_cap_deg)
    if not observed.any():
        fail("no texel is observed")
    obs = observed.ravel()
    d0 = truth - truth[observed].mean()
    spread = float(d0[observed].std())
    values = d0.ravel()

    jac = jacobian(problem, values, shape, T)
    rng = np.random.default_rng(0)
    direction = rng.standard_normal(values.size)
    check = []
    for jv, w in zip(jac, directional(problem, values, shape, direction, T)):
        if jv is not None:
            got = np.einsum("klcs,ls->klc", jv[1], direction[jv[0]])
            check.append(float(np.linalg.norm(got - w) / max(np.linalg.norm(w), 1e-300)))
    print(f"J against a directional derivative: relative error {max(check):.2e}", flush=True)

    # the targets less the model at the true height: the noise's estimate without a second
    # render, and the linear fit's residuals on the targets
    with_model = [None if v.samples.surface_pixels == 0 or im is None else _stacked(v.targets) - _stacked(im)
                  for v, im in zip(problem.views, problem.model_images(T.Float(values), shape))]
    covs = noise_covariance(problem, with_model, twin=twin)
    F_all, F_mean = fisher(jac, covs, values.size)
    Du, Dv = difference_operators(shape, wrap_u)
    eye = sparse.identity(values.size, format="csr")
    lap = (Du.T @ Du + Dv.T @ Dv).tocsr()
    du, dv = Du @ values, Dv @ values
    unit_prior = eye / float(np.mean(values[obs] ** 2)) + lap / float(np.mean((du ** 2 + dv ** 2)[obs]) / 2)

    if twin is not None:
        noise_name = "the renders' own noise"
        noise_only = [None if w is None else (_stacked(v.targets) - _stacked(u.targets)) / np.sqrt(2.0)
                      for v, u, w in zip(problem.views, twin.views, with_model)]
    else:
        noise_name = "Gaussian noise of Sigma"
        noise_only = [None if c is None else np.einsum("lab,klb->kla", np.linalg.cholesky(c),
                                                       rng.standard_normal((len(v.images), c.shape[0], 3)))
                      for v, c in zip(problem.views, covs)]

    fit_metrics = fit_metrics_of(args.fit) if args.fit else {}
    result = {"targets": str(args.targets), "fit": args.fit, "fit_height_rel_rmse": fit_metrics.get("height_rel_rmse"),
              "noise": "two renders' difference" if twin is not None else "residuals' spread between images",
              "observed_fraction": float(observed.mean()), "texels": list(shape), "supersample": cfg.supersample,
              "jacobian_check": max(check), "rows": []}
    material_jac = None
    # a shared weight w (bumpfit fit --shared-weight) weighs each image's residual less (1 - w) x
    # its view's mean; summed over the images that is the quadratic form of the images less
    # (1 - w^2) x their mean on one side only (shared_off)
    shared_weight = float(fit_metrics.get("shared_weight", cfg.shared_weight))    # the fit's, where given
    models = (("all images", 1.0), (f"shared weight {shared_weight:g}", shared_weight), ("moving light", 0.0))
    for data, w in models:
        shared_off = 1.0 - w * w
        F = (F_all - shared_off * F_mean).tocsr()
        ridge = RIDGE * float(F.diagonal()[obs].mean())
        crb = scored_error(F + ridge * eye, observed, spread)
        row = {"data": data, "shared_weight": w, "cramer_rao": crb, "linear_fit": {}}
        print(f"{data}: Cramer-Rao bound (no prior) {crb:.4f}", flush=True)
        for name, residuals in ((noise_name, noise_only), ("the targets", with_model)):
            g = residual_gradient(jac, covs, residuals, shared_off, values.size)
            errors = {}
            for factor in (0.0,) + PRIOR_FACTORS:
                P = ridge * eye if factor == 0.0 else factor * unit_prior
                x = values + splu((F + P).tocsc()).solve(g - P @ values)
                errors[str(factor)] = scored_rmse(x, values, observed, spread)
            row["linear_fit"][name] = errors
            print(f"  linear fit on {name}, prior x " + ", ".join(f"{k}: {v:.4f}" for k, v in errors.items()),
                  flush=True)
        if args.with_material:
            if material_jac is None:
                material_jac = MaterialColumns(problem, T).jacobian(values, shape)
            blocks = material_blocks(jac, covs, material_jac, None, shared_off, values.size)[:2]
            row["cramer_rao_material_unknown"] = scored_error(F + ridge * eye, observed, spread, material=blocks)
            print(f"  Cramer-Rao bound with the material unknown too (no prior) {row['cramer_rao_material_unknown']:.4f}",
                  flush=True)
            for name, residuals in ((noise_name, noise_only), ("the targets", with_model)):
                g = residual_gradient(jac, covs, residuals, shared_off, values.size)
                errors = {}
                for factor in (0.0,) + PRIOR_FACTORS:
                    P = ridge * eye if factor == 0.0 else factor * unit_prior
                    step = joint_solve(F + P, g - P @ values, jac, covs, material_jac, residuals, shared_off)
                    errors[str(factor)] = scored_rmse(values + step, values, observed, spread)
                row["linear_fit"][f"{name}, material fitted too"] = errors
                print(f"  linear fit on {name}, material fitted too, prior x " +
                      ", ".join(f"{k}: {v:.4f}" for k, v in errors.items()), flush=True)
        result["rows"].append(row)
    if args.gauss_newton:
        starts = [("the truth", values)]
        if args.fit:
            from bumpfit._base.files import read_exr
            fitted = read_exr(Path(args.fit) / "height.exr")
            fitted = (fitted[..., 0] if fitted.ndim == 3 else fitted) / targets.height_scale
            if fitted.shape != shape:
                fitted = resample(fitted, shape, wrap_u, T)
            starts.append(("the fit", (fitted - fitted[observed].mean()).ravel()))
        result["gauss_newton"] = []
        for start, x in starts:
            errors = [scored_rmse(x, values, observed, spread)]
            for _ in range(args.gauss_newton):
                x = gauss_newton_step(problem, x, shape, covs, 0.5 * unit_prior, 1.0, T)
                errors.append(scored_rmse(x, values, observed, spread))
            result["gauss_newton"].append({"start": start, "errors": errors})
            print(f"Gauss-Newton on the targets (moving light, the fit's prior) from {start}: " +
                  " -> ".join(f"{e:.4f}" for e in errors), flush=True)
    result["seconds"] = time.perf_counter() - t0
    if args.out:
        from bumpfit._base.files import write_json
        write_json(Path(args.out), result)
    print(f"observed {result['observed_fraction']:.3f}, the fit's own error "
          f"{result['fit_height_rel_rmse'] if result['fit_height_rel_rmse'] is not None else '-'}, "
          f"{result['seconds']:.0f} s")


if __name__ == "__main__":
    main()
