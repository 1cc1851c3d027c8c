"""Imaging: two-axis raster scans of synthetic samples, SPM image formation, distortion figures."""
