"""Fitting the sphere model (a sphere carrying a height field) to a photometric-stereo capture
in the DiLiGenT layout. (Work in progress: issue 18.)"""

from __future__ import annotations

from .._base.errors import BumpfitError


def add_capture_options(parser):
    parser.add_argument("--capture", default=None, metavar="DIR",
                        help="a DiLiGenT-layout capture folder to fit instead of --targets")
    parser.add_argument("--surface", choices=("sphere",), default="sphere",
                        help="the surface model fitted to a capture (default sphere)")


def cmd_fit_capture(args):
    raise BumpfitError("fit --capture is not built yet")
