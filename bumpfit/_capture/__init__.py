"""Real captures beside the rendering pipeline: the DiLiGenT photometric-stereo layout, robust
photometric stereo on the image-plane height field (the lecture's polygon), the Woodham
least-squares baseline, integration of normals into a height, and the capture report.

May import: ``_scene``, ``_base``.  Imported by: ``_fit``, ``_study``, the CLI.
"""
