"""Checkpoints of a fit: the optimiser's variables and Adam states mid-stage, or the composed
height at a stage boundary, with the log and elapsed time, fingerprinted by the fit's options."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import drjit as dr
import numpy as np

from .._base.errors import BumpfitError
from .._base.files import read_checkpoint, write_checkpoint


CHECKPOINT = "checkpoint.npz"


def _save_checkpoint(path, cfg, stage, it, variables, adam, log, elapsed, height=None, material=None,
                     reweighed=None, lobe_choice=None):
    """variables/adam: the optimiser's arrays and Adam states by name, mid-stage; or, at a
    stage boundary, None plus the composed height (and material unknowns) the next stage starts from.
    reweighed: what the reweighing set, if it has: {"weights": per view None or per image an
    array, "budget": the last stage's budget as cfg.extend_at_snr decided it, and what the
    metrics report of it: "weights_p5_p50_p95", "height_prior" (set_height_prior's weights)}.
    lobe_choice: with cfg.lobe "auto", the lobe the warm-ups chose (and their losses), once chosen."""
    reweighed = reweighed or {}
    payload = {"stage": np.array(stage), "it": np.array(it),
               "elapsed": np.array(elapsed), "log": np.array(json.dumps(log)),
               "reweighed": np.array(json.dumps({k: v for k, v in reweighed.items() if k != "weights"})),
               "lobe_choice": np.array(json.dumps(lobe_choice))}
    for v, per_image in enumerate(reweighed.get("weights") or []):
        for k, w in enumerate(per_image or []):
            payload[f"weights_{v}_{k}"] = np.asarray(w, np.float32)
    for key, value in (variables or {}).items():
        payload[f"var_{key}"] = np.asarray(value, np.float64)
    for key, (t, m, v) in (adam or {}).items():
        payload.update({f"adam_{key}_t": np.array(t), f"adam_{key}_m": np.asarray(m, np.float32),
                        f"adam_{key}_v": np.asarray(v, np.float32)})
    if height is not None:
        payload["height"] = np.asarray(height, np.float64)
    if material is not None:
        payload["material"] = np.asarray(material, np.float64)
    write_checkpoint(path, cfg.fingerprint(), payload)


def load_checkpoint(path, cfg):
    data = read_checkpoint(path, cfg.fingerprint(),
                           "was written with different fit options; rerun with the same options to resume")
    variables = {k[4:]: v for k, v in data.items() if k.startswith("var_")} or None
    adam = {k[5:-2]: (int(data[k]), data[k[:-2] + "_m"], data[k[:-2] + "_v"]) for k in data
            if k.startswith("adam_") and k.endswith("_t")} or None
    return {"stage": int(data["stage"]), "it": int(data["it"]), "values": variables, "adam": adam,
            "height": data.get("height"), "material": data.get("material"), "log": json.loads(str(data["log"])),
            "elapsed": float(data["elapsed"]), "reweighed": _reweighed(data),
            "lobe_choice": json.loads(str(data["lobe_choice"])) if "lobe_choice" in data else None}


def _reweighed(data):
    """The reweighing's state in a checkpoint ({} before it, or from a checkpoint without it)."""
    out = json.loads(str(data["reweighed"])) if "reweighed" in data else {}
    found = {}
    for key in data:
        if key.startswith("weights_"):
            v, k = (int(x) for x in key.split("_")[1:])
            found.setdefault(v, {})[k] = data[key]
    if found:
        out["weights"] = [[found[v][k] for k in sorted(found[v])] if v in found else None
                          for v in range(max(found) + 1)]
    return out


def _adam_states(opt):
    out = {}
    for key in opt.keys():
        t, m, v, _ = opt.state[key][3]
        out[key] = (int(np.array(t).ravel()[0]) if isinstance(t, dr.ArrayBase) else int(t), np.array(m), np.array(v))
    return out


def _restore_adam(opt, adam, T):
    for key, (t, m, v) in adam.items():
        # drjit 1.5's Adam keeps (value, promoted, lr, (t, m, v, v_max)) per parameter
        value, promoted, lr, (t0, _, _, _) = opt.state[key]
        opt.state[key] = (value, promoted, lr, (T.UInt([t]) if isinstance(t0, dr.ArrayBase) else t,
                                                T.Float(m), T.Float(v), None))


@contextlib.contextmanager
def checkpointed(out, name, resume):
    """The checkpoint path of a run in ``out``: it must exist to resume; Ctrl-C becomes a one-line
    error naming it; once the block (the fit and its outputs) finishes, the outputs supersede it."""
    ckpt = Path(out) / name
    if resume and not ckpt.is_file():
        raise BumpfitError(f"{out} has no {name} to resume from")
    try:
        yield ckpt
    except KeyboardInterrupt:
        raise BumpfitError(f"interrupted; the checkpoint is in {ckpt}: rerun with --resume to continue") from None
    ckpt.unlink(missing_ok=True)
