"""Target folders: images of one scene under several lights, plus ``manifest.json``.

manifest.json (version 2; version 1, without an environment, still loads)::

    {"format": "bumpfit-targets", "version": 2,
     "scene": {surface, material, camera,           # see _scene/serialize.py
               "environment": {"file": "environment.exr", "scale": 1.0, "to_world": [[4 x 4]]}},
     "normal_model": "tangent", "scheme": "bilinear",
     "height": {"shape": [H, W], "scale": 0.006},  # the height map's size and nominal scale
     "true_height": "height_true.exr",              # optional: world-unit truth, for metrics
     "images": [{"file": "target_000.exr", "light": {...}, "angle_deg": 0.0,
                 "camera": {...}, "environment_to_world": [[4 x 4]], "view": 0}, ...]}

An image entry may carry its own camera (the scene camera's fields) and the environment's
rotation for that image (a turntable turns the room with the camera, in the object's frame);
entries without them use the scene's.

Images are linear EXR, or 16-bit PNG (read at full depth, radiance = value / 65535). The
environment image is copied into the folder, so a folder is complete on its own. Unknown
versions and unknown keys are refused with a one-line error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._base.errors import BumpfitError
from .._base.files import read_exr, read_image, read_json, write_exr, write_json, write_png
from .._scene.environment import check_rotation
from .._scene.serialize import (camera_from_json, camera_to_json, check_keys, environment_to_json, light_from_json,
                                light_to_json, scene_from_json, scene_to_json)

MANIFEST = "manifest.json"
VERSIONS = (1, 2)
MANIFEST_KEYS = {"format", "version", "scene", "normal_model", "scheme", "height", "true_height", "images",
                 "true_material", "renderer"}
IMAGE_KEYS = {"file", "light", "angle_deg", "camera", "environment_to_world", "view"}
HEIGHT_KEYS = {"shape", "scale"}
ENVIRONMENT_FILE = "environment.exr"


@dataclass
class Targets:
    scene: object
    lights: list
    images: list                 # (H, W, 3) float32 arrays
    angles: list
    height_shape: tuple
    height_scale: float
    normal_model: str
    scheme: str
    true_height: np.ndarray | None
    folder: Path
    cameras: list = None         # per image: its own Camera, or None for the scene's
    env_rotations: list = None   # per image: the environment's 4 x 4 to_world, or None for the scene's
    views: list = None           # per image: the view index the manifest gives, or None
    material_known: bool = True  # the manifest states the material (else the fit recovers it)
    true_material: dict = None   # what rendered the targets, when the manifest says (for reports only)
    renderer: dict = None        # how they were rendered (for reports only)


def write_targets(folder, scene, lights, images, angles, height_shape, height_scale, normal_model, scheme,
                  true_height=None, cameras=None, env_rotations=None, views=None, renderer=None):
    folder = Path(folder)
    entries = []
    n = len(images)
    cameras, env_rotations, views = cameras or [None] * n, env_rotations or [None] * n, views or [None] * n
    for k, (light, img, angle) in enumerate(zip(lights, images, angles)):
        name = f"target_{k:03d}.exr"
        write_exr(folder / name, img)
        write_png(folder / f"target_{k:03d}.png", img)
        entry = {"file": name, "light": light_to_json(light), "angle_deg": float(angle)}
        if cameras[k] is not None:
            entry["camera"] = camera_to_json(cameras[k])
        if env_rotations[k] is not None:
            m = np.eye(4)
            m[:3, :3] = np.asarray(env_rotations[k], float)[:3, :3]
            entry["environment_to_world"] = m.tolist()
        if views[k] is not None:
            entry["view"] = int(views[k])
        entries.append(entry)
    scene_json = scene_to_json(scene)
    if scene.environment is not None:
        write_exr(folder / ENVIRONMENT_FILE, scene.environment.radiance_np())
        scene_json["environment"] = environment_to_json(scene.environment, ENVIRONMENT_FILE)
    manifest = {"format": "bumpfit-targets", "version": 2, "scene": scene_json,
                "normal_model": normal_model, "scheme": scheme,
                "height": {"shape": [int(height_shape[0]), int(height_shape[1])], "scale": float(height_scale)},
                "images": entries}
    if true_height is not None:
        write_exr(folder / "height_true.exr", true_height)
        manifest["true_height"] = "height_true.exr"
    if getattr(scene, "target_bsdf", None) is not None:
        manifest["true_material"] = scene.target_bsdf.describe(scene.material.albedo)
    if renderer:
        manifest["renderer"] = renderer
    write_json(folder / MANIFEST, manifest)


def load_targets(folder) -> Targets:
    folder = Path(folder)
    if not folder.is_dir():
        raise BumpfitError(f"no such targets folder: {folder}")
    mpath = folder / MANIFEST
    if not mpath.is_file():
        raise BumpfitError(f"{folder} has no {MANIFEST}")
    m = read_json(mpath)
    where = str(mpath)
    if not isinstance(m, dict) or not isinstance(m.get("images"), list) or not m["images"]:
        raise BumpfitError(f"{where}: expected an object with a non-empty 'images' list")
    if m.get("version") not in VERSIONS:
        raise BumpfitError(f"{where}: manifest version {m.get('version')!r} is not one this bumpfit reads "
                           f"({', '.join(map(str, VERSIONS))}); a newer bumpfit wrote it?")
    check_keys(m, MANIFEST_KEYS, where)
    scene = scene_from_json(m.get("scene", {}), where, folder=folder)
    lights, images, angles, cameras, rotations, views = [], [], [], [], [], []
    for k, entry in enumerate(m["images"]):
        if not isinstance(entry, dict) or "file" not in entry or "light" not in entry:
            raise BumpfitError(f"{where}: image entry {k} needs 'file' and 'light'")
        check_keys(entry, IMAGE_KEYS, f"{where} image entry {k}")
        img = read_image(folder / str(entry["file"]))
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, -1)
        if img.ndim != 3 or img.shape[2] not in (3, 4):
            raise BumpfitError(f"{folder / entry['file']}: expected an RGB image, got shape {img.shape}")
        img = img[..., :3]
        if not np.all(np.isfinite(img)):
            raise BumpfitError(f"{folder / entry['file']} has NaN or Inf pixels")
        plain = [i for i, c in enumerate(cameras) if c is None]       # images taken with the scene's camera
        if "camera" not in entry and plain and img.shape != images[plain[0]].shape:
            raise BumpfitError(f"{entry['file']} is {img.shape[1]} x {img.shape[0]} but "
                               f"{m['images'][plain[0]]['file']} is {images[plain[0]].shape[1]} x {images[plain[0]].shape[0]}")
        lights.append(light_from_json(entry["light"], f"{where} image {k}"))
        camera = None
        if entry.get("camera") is not None:
            camera = camera_from_json(entry["camera"], f"{where} image {k}")
            try:
                camera.basis()                       # refuses origin = target and up along the view
            except BumpfitError as e:
                raise BumpfitError(f"{where}: image {k}'s camera is degenerate: {e}") from None
            if (camera.width, camera.height) != (img.shape[1], img.shape[0]):
                raise BumpfitError(f"{where}: image {k}'s camera is {camera.width} x {camera.height} but "
                                   f"{entry['file']} is {img.shape[1]} x {img.shape[0]}")
        rotation = None
        if entry.get("environment_to_world") is not None:
            if scene.environment is None:
                raise BumpfitError(f"{where}: image {k} turns an environment the scene does not have")
            rotation = check_rotation(entry["environment_to_world"], f"{where} image {k}'s environment_to_world")
        images.append(img)
        cameras.append(camera)
        rotations.append(rotation)
        views.append(entry.get("view"))
        angles.append(float(entry.get("angle_deg", 0.0)))
    plain = [i for i, c in enumerate(cameras) if c is None]
    if plain:                            # the scene's camera takes the size of the images it took
        H, W = images[plain[0]].shape[:2]
        if (scene.camera.width, scene.camera.height) != (W, H):
            from dataclasses import replace
            scene = replace(scene, camera=replace(scene.camera, width=W, height=H))
    h = m.get("height", {})
    check_keys(h, HEIGHT_KEYS, f"{where} height")
    try:
        shape = (int(h["shape"][0]), int(h["shape"][1]))
        scale = float(h.get("scale", 0.01))
    except (KeyError, TypeError, ValueError, IndexError):
        raise BumpfitError(f"{where}: 'height' needs 'shape': [H, W] and a 'scale'") from None
    if min(shape) < 1 or not scale > 0:
        raise BumpfitError(f"{where}: height shape must be positive and scale > 0")
    truth = None
    if m.get("true_height"):
        truth = read_exr(folder / str(m["true_height"]))
        truth = truth[..., 0] if truth.ndim == 3 else truth
    return Targets(scene=scene, lights=lights, images=images, angles=angles, height_shape=shape,
                   height_scale=scale, normal_model=str(m.get("normal_model", "tangent")),
                   scheme=str(m.get("scheme", "bilinear")), true_height=truth, folder=folder,
                   cameras=cameras, env_rotations=rotations, views=views,
                   material_known="material" in m.get("scene", {}), true_material=m.get("true_material"),
                   renderer=m.get("renderer"))
