"""Turning a scene into images, differentiably: the deterministic Dr.Jit shader, bumpfit's BSDF
plugin and scene conversion for Mitsuba's integrators, and the front door that picks a backend.

May import: ``_scene``, ``_base``.  Imported by: ``_fit``, ``_study``, the CLI.
"""
