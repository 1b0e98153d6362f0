"""The package version (layer 0: the result writer and the CLI import it from here, not from
the top-level package, which imports them)."""

__version__ = "0.2.0"
