"""nanopos_bringup."""
