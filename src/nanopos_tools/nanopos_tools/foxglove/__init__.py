"""Foxglove bridge helpers: display decimation, channel schemas, parameter conversion and
mirroring, and a minimal Foxglove WebSocket protocol client (tests, benchmark)."""
