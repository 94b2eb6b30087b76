"""Experiment, rig and controller YAML files (package so they ship in the wheel)."""
