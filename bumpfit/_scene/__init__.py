"""What is rendered, described once for both renderers: surfaces with exact differential
geometry (sphere, polygon), height fields and their derivative schemes, the perturbed-normal
models and their error law, environments (lat-long, cube map) and the normalisation cube map,
materials, lights and cameras, and scenes to and from Mitsuba XML and JSON.

May import: ``_base``.  Imported by: ``_render``, ``_fit``, ``_capture``, ``_study``, the CLI.
"""
