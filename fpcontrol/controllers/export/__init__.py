"""Controllers that leave the toolkit: the export directory and its loader, C libraries."""
from .cbuild import CController, compile_library, stack_usage
from .clib import C_MANIFEST, export_c, load_c_controller, read_c_manifest
from .directory import FORMAT_VERSION, MANIFEST, controller_summary, design_sha256, export_controllers
from .load import LoadedControllers, load_controllers

__all__ = ["CController", "C_MANIFEST", "FORMAT_VERSION", "LoadedControllers", "MANIFEST", "compile_library",
           "controller_summary", "design_sha256", "export_c", "export_controllers", "load_c_controller",
           "load_controllers", "read_c_manifest", "stack_usage"]
