"""The version of oprl (the package, its files' provenance and the man pages say it)."""

__version__ = "0.1.0"
