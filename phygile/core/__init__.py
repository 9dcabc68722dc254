"""Shared, dependency-free helpers: atomic artifact I/O, params, rotation math."""
