"""The in-process simulator: the same brains and messages over an in-memory bus."""
