"""Measurements and showcases built on everything below: the normal-model validation, the bench,
the peers bumpfit is measured against (Mitsuba's recipe, classic photometric stereo), the orange
demo and the report figures.

May import: every room.  Imported by: the CLI (and experiments/).
"""
