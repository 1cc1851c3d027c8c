"""Thesis reproductions of this package: see nanopos_plant.reproduction."""
