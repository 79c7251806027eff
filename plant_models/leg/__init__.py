"""The one-legged robot's model: equations (derive.py, symbolic.py), the FMU (model.c,
fmu_spec.py), its linear form at an equilibrium (linear.py). Importing the package imports
nothing else (the leg's rig reads :data:`PHYSICAL` from here when the registry loads)."""

#: the leg's masses, inertias and lengths (derive.PARAMS less the transmission ratio n and g):
#: what a perturbed leg may change (a Monte Carlo's default draw, the identification's set)
PHYSICAL = ("L1", "Lc1x", "Lc1y", "Lc2", "M1", "M2", "I1", "I2", "Im")
