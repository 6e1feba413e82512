"""Shared test helpers (builders, stand-ins, clients); the fixtures that use them live in the conftest files."""
