"""The foundation every room stands on: the one user-facing error type, the choice of Dr.Jit's
backend (a safe libLLVM, the Mitsuba variant, array types), files in and out (EXR, PNG, JSON,
CSV, checkpoints, all written atomically) and output folders.

May import: nothing else of bumpfit.  Imported by: every other room.
"""
