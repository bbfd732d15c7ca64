"""Whole studies built on the evaluation: the paper's experiments (S1, S2, RW), grids of
runs (sweep), the demo, the plant calibration and the annotation efficiency of Figs. 8 / 11."""
