"""The one exception type for a user's mistakes."""


class MyRMBError(Exception):
    """A bad argument, a bad or missing file, missing weights: something the user can fix.

    The CLI prints the message as one line on stderr and exits with status 2. Any other
    exception is a bug and keeps its traceback.
    """
