"""nanopos_tools."""
