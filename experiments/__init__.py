"""Experiments: the paper's analyses as files, run over all cores, with figures and reports."""
