"""The Rerun view of a world: the only package that imports ``rerun``; nothing imports it."""
