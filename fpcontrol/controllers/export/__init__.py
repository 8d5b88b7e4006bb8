"""Controllers that leave the toolkit: the export directory, its loader, C libraries."""
from .directory import MANIFEST, controller_summary, export_controllers

__all__ = ["MANIFEST", "controller_summary", "export_controllers"]
