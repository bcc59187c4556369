"""Experiment protocols over the learning layer: the adaptation metrics (delta, tau, sigma) and, later, the
adaptation protocol, sweeps and reports."""
