"""nanopos_ident."""
