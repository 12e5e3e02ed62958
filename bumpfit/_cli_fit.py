"""CLI commands for fitting (added by the fit module)."""


def add_commands(sub, add_device_options, positive_int, finite_float):
    return None
