"""Design files read and validated into one typed :class:`Design` (TOML reader private)."""
from .loader import Design, load_design, loads_design

__all__ = ["Design", "load_design", "loads_design"]
