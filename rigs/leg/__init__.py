"""The one-legged robot's rig: its wiring (assemble), encoders (sensors), studies (analyze*)."""
