"""The biped's rig: its wiring (assemble), Poincare map, gait optimisation, plots, review."""
