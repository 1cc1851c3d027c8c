"""nanopos_control."""
