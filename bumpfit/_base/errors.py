"""The one exception type bumpfit raises for problems a user can fix (bad input, missing system
library). The CLI turns it into a one-line message and exit status 2."""


class BumpfitError(Exception):
    """A problem with the user's input or machine, described in one sentence."""
