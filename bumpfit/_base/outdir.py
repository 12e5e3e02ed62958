"""Output folders: created fresh, never overwritten without --force, cleaned of a killed run's temporaries on --resume."""

from __future__ import annotations

import re
from pathlib import Path

from .errors import BumpfitError




# atomic_path's temporaries: ".<final name>.<8 random characters><suffix>"
_TEMPORARY = re.compile(r"^\.[^/]+\.[a-z0-9_]{8}\.(npz|exr|png|json|csv|gif)$")


def prepare_out_dir(out, force: bool, resume: bool) -> Path:
    """Create ``out``; refuse an existing one unless --force (or --resume, which needs it)."""
    out = Path(out)
    if resume:
        if not out.is_dir():
            raise BumpfitError(f"--resume needs the earlier run's folder, and {out} does not exist")
        for stale in out.iterdir():       # temporaries of writes that a kill interrupted
            if _TEMPORARY.match(stale.name):
                stale.unlink(missing_ok=True)
        return out
    if out.exists() and not force:
        raise BumpfitError(f"{out} exists; pass --force to write into it (or --resume to continue a fit)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BumpfitError(f"cannot create {out}: {e.strerror or e}") from None
    probe = out / ".bumpfit-write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise BumpfitError(f"{out} is not writable: {e.strerror or e}") from None
    return out
