"""The MuJoCo engine of the three-link snake and everything that needs both engines."""

#: The package's version, its one source: pyproject.toml reads it (tool.setuptools.dynamic); `snake --version`.
__version__ = "0.2.0"
