"""Command-line plumbing shared by every karma command (the commands themselves live beside
what they run: ``sim/cli.py``, ``agent/cli.py``, ``coordinator/cli.py``, ...)."""
