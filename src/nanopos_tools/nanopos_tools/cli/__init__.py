"""The nanopos command line."""
