"""Recovering d(u, v) from images: the fit's configuration, its unknowns (height pyramid,
material), the objectives rendered by the shader or by Mitsuba (both built on ``objective``),
the optimisers (Dr.Jit's Adam, optimistix through the JAX bridge), observability, target
folders, checkpoints, metrics and outputs. ``driver.fit`` is the loop that ties them together.

May import: ``_render``, ``_scene``, ``_capture`` (to read captures), ``_base``.
Imported by: ``_study``, the CLI.
"""
