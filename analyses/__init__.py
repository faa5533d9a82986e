"""The paper's analyses as experiment files (karma-experiments run NAME)."""
