"""Warehouse maps shipped with the project, as data (see README.md here for where each comes from)."""
