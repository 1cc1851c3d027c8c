"""nanopos_plant."""
