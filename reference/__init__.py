"""The authors' reference runs and the paper's published logs, as data (see README.md here)."""
