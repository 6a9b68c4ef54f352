"""The base of every error mapless raises for bad input (a file, a scene, an episode, a preset, a checkpoint).

Each subclass lives with the code that raises it; its message names the file or object and the problem, so the
CLI prints it as one line and exits 2.
"""


class MaplessError(ValueError):
    """Bad input, with a message that names the file or object and the problem."""
