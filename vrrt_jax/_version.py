"""The package's version (the same as ``pyproject.toml``'s), importable from any module."""

__version__ = "0.1.0"
