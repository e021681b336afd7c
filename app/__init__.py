"""Drover's service layer: CLI, experiment presets, metrics, progress and job entry points."""
