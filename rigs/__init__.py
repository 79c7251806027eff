"""Rigs: one package per robot (its wiring, sensors, scenario sections, studies, CLI verbs)."""
